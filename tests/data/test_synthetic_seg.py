import numpy as np
import pytest
import torch

from meteornet.data.generated.synthetic_seg import (
    CLASSES,
    MOTION_PAIRS,
    SegSceneConfig,
    SyntheticSeg,
    make_seg_sequence,
)


def test_items_are_deterministic_and_shaped():
    ds = SyntheticSeg("train", 3, seed=4, config=SegSceneConfig(num_frames=3, num_points=500))
    a, b = ds[1], ds[1]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert a["points"].shape == (3, 500, 3) and a["labels"].shape == (3, 500) and a["backward_flow"].shape == (3, 500, 3)
    assert a["labels"].dtype == torch.int64 and int(a["labels"].max()) < len(CLASSES)
    assert not torch.equal(ds[0]["points"], ds[1]["points"])
    other = SyntheticSeg("test", 3, seed=4, config=SegSceneConfig(num_frames=3, num_points=500))
    assert not torch.equal(other[1]["points"], a["points"])


def test_backward_flow_is_a_rigid_motion_per_object():
    d = make_seg_sequence(11, SegSceneConfig(num_frames=3, num_points=3000, noise=0.0))
    x, f, inst, lab = d["points"].double(), d["backward_flow"].double(), d["instance"], d["labels"]
    checked = 0
    for t in range(3):
        for k in inst[t].unique().tolist():
            sel = inst[t] == k
            if k < 0 or sel.sum() < 8:
                continue
            src, dst = x[t, sel], x[t, sel] + f[t, sel]
            c = int(lab[t, sel][0])
            if c in (4, 6) or c < 4:  # static stuff, parked cars, standing persons do not move
                assert f[t, sel].abs().max() < 1e-5
                continue
            # dst = R src + c with R a rotation about z: fit by least squares, residual ~ 0
            A = torch.cat([src, torch.ones(len(src), 1, dtype=src.dtype)], 1)
            sol = torch.linalg.lstsq(A, dst).solution
            R = sol[:3].T
            assert (A @ sol - dst).abs().max() < 1e-3
            assert torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-3) and abs(R[2, 2] - 1) < 1e-3
            speed = float(f[t, sel][:, :2].mean(0).norm())
            lo, hi = (0.35, 1.3) if c == 5 else (0.09, 0.27)
            assert lo < speed < hi, (CLASSES[c], speed)
            checked += 1
    assert checked >= 3


def test_shares_and_motion_pairs():
    counts = np.zeros(len(CLASSES))
    for s in range(12):
        counts += np.bincount(make_seg_sequence(s, SegSceneConfig(num_frames=1, num_points=2000))["labels"].flatten().numpy(),
                              minlength=len(CLASSES))
    share = counts / counts.sum()
    cfg = SegSceneConfig()
    assert share[0] == pytest.approx(cfg.shares[0] / sum(cfg.shares), abs=0.02)
    for a, b in MOTION_PAIRS:  # both members of a pair are common
        assert share[a] > 0.02 and share[b] > 0.02


def test_sensor_sampling_thins_far_points():
    near = make_seg_sequence(3, SegSceneConfig(num_frames=1, num_points=3000))["points"][0]
    sensor = make_seg_sequence(3, SegSceneConfig(num_frames=1, num_points=3000, sampling="sensor"))["points"][0]
    assert sensor.shape == near.shape
    assert float(sensor[:, :2].norm(dim=1).median()) < float(near[:, :2].norm(dim=1).median())


def test_bad_config():
    with pytest.raises(ValueError, match="sampling must be"):
        make_seg_sequence(0, SegSceneConfig(sampling="lidar"))
    with pytest.raises(ValueError, match="shares must be 6"):
        make_seg_sequence(0, SegSceneConfig(shares=(1.0, 1.0)))
    with pytest.raises(ValueError, match="split must be one of"):
        SyntheticSeg("dev", 2)
    with pytest.raises(IndexError):
        SyntheticSeg("train", 2)[2]
