"""Prefilling a generated dataset's disk cache: every item once, and no orphaned worker."""

import os

import pytest

from meteornet.reproduce.prefill import _fill, prefill

DATA = {"name": "synthetic_flow", "train_size": 3, "val_size": 1, "test_size": 2, "params": {"num_points": 64}}


@pytest.mark.slow
def test_prefill_makes_every_item_once_and_resumes(tmp_path):
    data = {**DATA, "cache": str(tmp_path)}
    n, _ = prefill(data, 2, jobs=1)
    assert n == 6 and len(list(tmp_path.rglob("*.npz"))) == 6
    stamp = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*.npz")}
    prefill(data, 2, jobs=2)  # read back, never made again
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*.npz")} == stamp
    with pytest.raises(ValueError, match="prefill needs data.cache to be a folder"):
        prefill({**DATA, "cache": "memory"}, 2)


def test_a_worker_whose_parent_is_gone_stops(tmp_path):
    data = {**DATA, "cache": str(tmp_path)}
    assert _fill((data, "train", 2, 0, 3, os.getppid())) == 3  # its parent alive: every item
    assert _fill((data, "val", 2, 0, 1, -1)) == 0  # another parent: nothing made
    assert len(list(tmp_path.rglob("*.npz"))) == 3
