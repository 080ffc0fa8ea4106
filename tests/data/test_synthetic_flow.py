import numpy as np
import pytest
import torch

from meteornet.data.generated.synthetic_flow import (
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


def test_ego_motion_same_points_is_one_rigid_motion_of_the_whole_scene():
    """Rung (a) of the learning ladder: a moving sensor, nothing else moving, the same
    surface points in every frame: frame t+1 is frame t under one rigid map, and the flow is
    that map's displacement for every point, ground included."""
    cfg = FlowSceneConfig(num_frames=3, num_points=400, noise=0.0, max_speed=0.0, max_accel=0.0, max_yaw=0.0,
                          ego_speed=1.0, ego_yaw=0.1, resample=False, parts=(2, 4), terrain=0.3)
    for seed in range(3):
        s = make_flow_sequence(seed, cfg)
        p, q = s["points"][1].double().numpy(), s["points"][2].double().numpy()
        torch.testing.assert_close(s["points"][1] + s["flow"], s["points"][2], atol=1e-5, rtol=0)
        r, t = kabsch(p, q)
        assert np.abs(p @ r.T + t - q).max() < 1e-4
        # the backward flow carries frame t to t-1 exactly, for the same points
        torch.testing.assert_close(s["points"][1] + s["backward_flow"][1], s["points"][0], atol=1e-5, rtol=0)
        assert torch.equal(s["backward_flow"][0], torch.zeros_like(s["backward_flow"][0]))


def test_compound_objects_move_rigidly_and_terrain_is_static_in_the_world():
    cfg = FlowSceneConfig(num_points=1500, noise=0.0, parts=(3, 6), terrain=0.4, ego_speed=0.0)
    for seed in range(3):
        s = make_flow_sequence(seed, cfg)
        ref = s["points"].shape[0] - 2
        obj = s["object_id"][ref].numpy()
        p = s["points"][ref].double().numpy()
        q = p + s["flow"].double().numpy()
        ground = obj == -1
        assert np.abs(s["flow"][ground].numpy()).max() == 0
        assert np.abs(p[ground, 2]).max() > 0.05  # the terrain is not flat
        for k in set(obj.tolist()) - {-1}:
            sel = obj == k
            if sel.sum() >= 4:
                r, t = kabsch(p[sel], q[sel])
                assert np.abs(p[sel] @ r.T + t - q[sel]).max() < 1e-4


def test_default_options_keep_the_former_scenes():
    """The new options (ego motion, parts, terrain, resample) at their defaults leave the
    generated scenes of earlier versions unchanged (same draws, same values)."""
    s = make_flow_sequence(5, FlowSceneConfig(num_points=300))
    t = make_flow_sequence(5, FlowSceneConfig(num_points=300, parts=(1, 1), terrain=0.0, ego_speed=0.0, resample=True))
    assert all(torch.equal(s[k], t[k]) for k in s)
