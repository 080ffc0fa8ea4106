"""Generating a disk-cached dataset's items ahead of a grid of runs, in several processes.

Every run of ``meteornet reproduce synthetic --data lidar`` reads the same generated sequences
(a run of fewer frames their last frames), which a run would otherwise generate one by one in
its first epoch. :func:`prefill` makes every item of every split once, ``jobs`` processes at a
time, into the dataset's disk cache (``data.cache``, a folder; each item written atomically,
an item already there read back and kept), so an interrupted prefill resumes.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

SPLITS = ("train", "val", "test")


def _fill(job: tuple) -> int:
    """Make items ``lo .. hi-1`` of a split; stops early (returning how many it made) once the
    process that gave the job (pid ``parent``) is gone, so a killed prefill leaves no worker
    casting rays behind it."""
    import torch

    from ..data.registry import build_dataset

    torch.set_num_threads(1)
    data, split, frames, lo, hi, parent = job
    ds = build_dataset(data, split, frames)
    for i in range(lo, hi):
        if os.getppid() != parent:
            return i - lo
        ds[i]
    return hi - lo


def prefill(data, num_frames: int, jobs: int = 1) -> tuple[int, float]:
    """Make every item of the ``data`` section's splits (a ``DataConfig`` or its dict;
    ``num_frames``: the generated sequences' length) in its disk cache; returns (items, seconds)."""
    from ..data.registry import build_dataset, data_config

    data = data_config(data)
    cache = data.cache
    if cache in (None, "none", "memory"):
        raise ValueError(f"prefill needs data.cache to be a folder, got {cache!r}")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    parent = os.getppid() if jobs == 1 else os.getpid()  # of the process that runs _fill
    work = []
    for split in SPLITS:
        n = len(build_dataset(data, split, num_frames))
        step = max(1, math.ceil(n / (4 * jobs)))
        work += [(data, split, num_frames, lo, min(n, lo + step), parent) for lo in range(0, n, step)]
    t0 = time.perf_counter()
    if jobs == 1:
        done = sum(_fill(w) for w in work)
    else:
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as ex:
            done = sum(ex.map(_fill, work))
    return done, time.perf_counter() - t0
