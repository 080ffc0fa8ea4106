"""data.backward_flow=icp: chained-flow grouping's backward flows estimated from the clouds."""

import math

import numpy as np
import pytest
import torch

from meteornet.data.registry import RigidBackwardFlows, build_dataset
from meteornet.data.pipeline.wrappers import EpochItems
from meteornet.ops.rigid import rigid_flow


def _rotation_z(deg: float) -> torch.Tensor:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class RigidWorld(torch.utils.data.Dataset):
    """Frames of one static cloud seen from a sensor that turns and drives: frame t's points are
    frame t-1's moved by a known rigid map (and shuffled), so the true backward flow is known."""

    def __init__(self, n: int = 3, frames: int = 3, points: int = 400, flow_task: bool = True, draws: bool = False):
        self.n, self.frames, self.points, self.flow_task, self.reads = n, frames, points, flow_task, 0
        if draws:
            self.get_epoch = lambda i, epoch: self._item(i, shift=0.1 * (epoch + 1))

    def __len__(self):
        return self.n

    def describe(self):
        return {"name": "rigid_world", "n": self.n, "frames": self.frames}

    def _item(self, i, shift=0.0):
        self.reads += 1
        g = torch.Generator().manual_seed(i)
        world = torch.rand(self.points, 3, generator=g) * torch.tensor([20.0, 20.0, 3.0]) + shift
        R, t = _rotation_z(4.0), torch.tensor([0.6, 0.1, 0.0])
        frames, true_back = [world], [torch.zeros(self.points, 3)]
        for _ in range(1, self.frames):  # x_t = R^T (x_{t-1} - t): the sensor moved by (R, t)
            prev = frames[-1]
            nxt = (prev - t) @ R
            perm = torch.randperm(self.points, generator=g)
            frames.append(nxt[perm])
            true_back.append(prev[perm] - nxt[perm])
        item = {"points": torch.stack(frames), "true_back": torch.stack(true_back),
                "backward_flow": torch.full((self.frames, self.points, 3), 99.0)}
        if self.flow_task:
            item.update(flow=torch.zeros(self.points, 3), mask=torch.ones(self.points, dtype=torch.bool))
        return item

    def __getitem__(self, i):
        return self._item(i)


@pytest.mark.slow
def test_the_estimate_is_icp_of_each_frame_onto_the_one_before_and_recovers_a_rigid_motion():
    for flow_task in (True, False):
        ds = RigidBackwardFlows(RigidWorld(flow_task=flow_task), cache="none")
        item = ds[1]
        bf, pts = item["backward_flow"], item["points"]
        assert bf.shape == pts.shape and bf.dtype == torch.float32
        assert torch.equal(bf[0], torch.zeros_like(bf[0]))  # no earlier frame in the item
        last = 1 if flow_task else 2  # a scene-flow item's newest frame: the target's inverse, never estimated
        assert torch.allclose(bf[1], rigid_flow(pts[1], pts[0]))
        torch.testing.assert_close(bf[1:last + 1], item["true_back"][1:last + 1], atol=1e-3, rtol=0)
        if flow_task:
            assert torch.equal(bf[2], torch.zeros_like(bf[2]))
        assert torch.equal(pts, RigidWorld(flow_task=flow_task)[1]["points"])  # everything else as read


def test_plain_reads_are_estimated_once_in_memory_or_on_disk(tmp_path, monkeypatch):
    calls = []
    real = RigidBackwardFlows._estimate
    monkeypatch.setattr(RigidBackwardFlows, "_estimate", lambda self, item: calls.append(1) or real(self, item))
    mem = RigidBackwardFlows(RigidWorld(), cache="memory")
    a = mem[2]
    assert torch.equal(mem[2]["backward_flow"], a["backward_flow"]) and len(calls) == 1
    none = RigidBackwardFlows(RigidWorld(), cache="none")
    none[2], none[2]
    assert len(calls) == 3
    disk = RigidBackwardFlows(RigidWorld(), cache=str(tmp_path))
    b = disk[2]
    assert len(calls) == 4 and torch.equal(b["backward_flow"], a["backward_flow"])
    (folder,) = [p for p in tmp_path.iterdir()]
    assert folder.name.startswith("rigidbackwardflows-") and sorted(p.name for p in folder.glob("*.npz")) == ["0000002.npz"]
    again = RigidBackwardFlows(RigidWorld(), cache=str(tmp_path))[2]  # a new process: read from the folder
    assert len(calls) == 4 and torch.equal(again["backward_flow"], a["backward_flow"])
    other = RigidBackwardFlows(RigidWorld(frames=4), cache=str(tmp_path))  # another dataset: another folder
    assert other.folder != folder
    (folder / "0000002.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cached backward flow .*0000002.npz is damaged"):
        RigidBackwardFlows(RigidWorld(), cache=str(tmp_path))[2]


def test_each_epoch_draw_is_estimated_from_its_own_points():
    ds = RigidBackwardFlows(RigidWorld(draws=True), cache="memory")
    train = EpochItems(ds, None, seed=0)
    e0, e1 = train[(1, 0)], train[(1, 1)]
    assert not torch.equal(e0["points"], e1["points"])
    for item in (e0, e1):
        assert torch.allclose(item["backward_flow"][1], rigid_flow(item["points"][1], item["points"][0]))
    assert torch.allclose(train[1]["backward_flow"][1], rigid_flow(train[1]["points"][1], train[1]["points"][0]))


def test_the_data_option_replaces_a_datasets_flows_and_is_checked(tmp_path):
    cfg = {"name": "synthetic_flow", "train_size": 2, "params": {"num_frames": 4, "num_points": 128}, "cache": str(tmp_path)}
    given = build_dataset(cfg, "train", 3)[1]
    est = build_dataset({**cfg, "backward_flow": "icp"}, "train", 3)
    assert isinstance(est, RigidBackwardFlows)
    item = est[1]
    assert item.keys() == given.keys()
    assert all(torch.equal(item[k], given[k]) for k in item if k != "backward_flow")
    assert torch.allclose(item["backward_flow"][1], rigid_flow(given["points"][1], given["points"][0]))
    assert not torch.equal(item["backward_flow"], given["backward_flow"])
    assert len([p for p in tmp_path.iterdir() if p.name.startswith("rigidbackwardflows-")]) == 1
    assert np.load(next(tmp_path.glob("rigidbackwardflows-*/0000001.npz")))["backward_flow"].shape == (3, 128, 3)
    with pytest.raises(ValueError, match="data.backward_flow must be 'given' .*or 'icp'"):
        build_dataset({**cfg, "backward_flow": "exact"}, "train", 3)


@pytest.mark.slow
def test_a_chained_network_trains_on_estimated_flows(tmp_path):
    from tests.engine.helpers import tiny_config

    from meteornet.engine.trainer import fit

    out = tmp_path / "run"
    fit(tiny_config("flow", out, "model.grouping=chained", "num_frames=3", "data.backward_flow=icp", "train.max_steps=2"))
    state = torch.load(out / "last.pt", weights_only=True)
    assert state["step"] == 2 and state["config"]["data"]["backward_flow"] == "icp"


def test_a_pool_of_points_is_estimated_once_from_the_whole_pool(tmp_path, monkeypatch):
    pytest.importorskip("trimesh")
    calls = []
    real = RigidBackwardFlows._estimate
    monkeypatch.setattr(RigidBackwardFlows, "_estimate", lambda self, item: calls.append(item["points"].shape) or real(self, item))
    cfg = {"name": "lidar_flow", "train_size": 2, "cache": str(tmp_path), "backward_flow": "icp",
           "params": {"num_frames": 3, "num_points": 64, "pool": 256, "sensor": "vlp16", "ground": "remove"}}
    train = EpochItems(build_dataset(cfg, "train", 3), None, seed=0)
    e0, e1 = train[(1, 0)], train[(1, 1)]
    assert calls == [(3, 256, 3)]  # the pool's 256 points, once: not each epoch's 64
    assert not torch.equal(e0["points"], e1["points"])  # a fresh subset every epoch ...
    pool = RigidBackwardFlows(build_dataset({**cfg, "backward_flow": "given", "params": {**cfg["params"], "pool": 0,
                                                                                          "num_points": 256}}, "train", 3),
                              cache="none")[1]
    for item in (e0, e1):  # ... whose flows are the pool's, at its points
        for t in range(3):
            at = [int(torch.nonzero((pool["points"][t] == p).all(-1))[0]) for p in item["points"][t]]
            assert torch.allclose(item["backward_flow"][t], pool["backward_flow"][t, at], atol=1e-6)
    assert torch.allclose(e0["backward_flow"][1], rigid_flow(pool["points"][1], pool["points"][0])[
        [int(torch.nonzero((pool["points"][1] == p).all(-1))[0]) for p in e0["points"][1]]], atol=1e-5)
