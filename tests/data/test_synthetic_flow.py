import numpy as np
import pytest
import torch

from meteornet.data.synthetic_flow import (
    FlowSceneConfig,
    SyntheticFlow,
    make_flow_sequence,
)


def kabsch(p: np.ndarray, q: np.ndarray):
    pc, qc = p.mean(0), q.mean(0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    return r, qc - r @ pc


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_flow_is_the_rigid_motion_of_every_object(seed):
    s = make_flow_sequence(seed, FlowSceneConfig(noise=0.0))
    T = s["points"].shape[0]
    p = s["points"][T - 2].double().numpy()
    q = p + s["flow"].double().numpy()
    obj = s["object_id"][T - 2].numpy()
    assert np.abs(s["flow"][obj == -1].numpy()).max() == 0  # the ground is static
    for k in set(obj.tolist()) - {-1}:
        sel = obj == k
        if sel.sum() < 4:
            continue
        r, t = kabsch(p[sel], q[sel])
        assert np.abs(p[sel] @ r.T + t - q[sel]).max() < 1e-4
        assert abs(np.linalg.det(r) - 1) < 1e-6


def test_frames_are_sampled_independently_and_mask_marks_leaving_points():
    cfg = FlowSceneConfig(noise=0.0, max_speed=3.0)
    for seed in range(5):
        s = make_flow_sequence(seed, cfg)
        a, b = s["points"][-2], s["points"][-1]
        same = (a.unsqueeze(1) == b.unsqueeze(0)).all(-1).any()
        assert not same  # no point of the reference frame recurs in the next one
        nxt = a + s["flow"]
        inside = nxt[:, :2].abs().amax(1) < cfg.extent / 2
        assert torch.equal(inside, s["mask"])
    assert s["points"].shape == (4, 2048, 3) and s["points"].dtype == torch.float32


def test_noise_and_determinism():
    a = make_flow_sequence(7)
    b = make_flow_sequence(7)
    assert all(torch.equal(a[k], b[k]) for k in a)
    clean = make_flow_sequence(7, FlowSceneConfig(noise=0.0))
    d = (a["points"] - clean["points"]).double()
    assert 0.005 < d.std() < 0.02  # noise=0.01 by default
    assert torch.equal(a["flow"], clean["flow"])  # the ground truth is the motion, not the noise


def test_dataset_items_and_loader():
    ds = SyntheticFlow("train", 6, seed=1, config=FlowSceneConfig(num_points=256))
    x = ds[2]
    assert x["points"].shape == (4, 256, 3) and x["flow"].shape == (256, 3) and x["sequence_id"] == 2
    assert torch.equal(ds[2]["points"], x["points"])
    assert not torch.equal(SyntheticFlow("val", 6, seed=1, config=ds.config)[2]["points"], x["points"])
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3)))
    assert batch["points"].shape == (3, 4, 256, 3) and batch["mask"].shape == (3, 256)
    with pytest.raises(IndexError):
        ds[6]
    with pytest.raises(ValueError, match="split must be one of"):
        SyntheticFlow("dev", 3)
    with pytest.raises(ValueError, match="num_frames >= 2"):
        SyntheticFlow("train", 3, config=FlowSceneConfig(num_frames=1))
