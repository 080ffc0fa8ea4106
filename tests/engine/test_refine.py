"""Test-time refinement of a scene flow by rigid motions (``meteornet.engine.refine``), on
scenes whose every motion is known: a static world seen from a moving sensor and bodies that
move on their own, the network's flow played by the truth plus noise."""

import numpy as np
import pytest
import torch

from meteornet.engine.refine import refine_flow
from meteornet.ops.rigid import icp


def _rot(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _scene(rng, resample):
    """Ground, two walls and two boxes (sensor frame of scan 1); scan 2 after the sensor moved
    0.8 m forward turning 2 degrees, box 0 driving 1.5 m along y, box 1 parked. Returns p1, p2,
    the true flow of p1 and which points belong to the moving box."""
    def world(n):
        g = np.c_[rng.uniform(-20, 20, (n, 2)), np.full(n, -1.7)]
        w1 = np.c_[rng.uniform(-20, 20, n // 4), np.full(n // 4, 12.0), rng.uniform(-1.7, 3, n // 4)]
        w2 = np.c_[np.full(n // 4, -15.0), rng.uniform(-12, 12, n // 4), rng.uniform(-1.7, 3, n // 4)]
        return np.concatenate([g, w1, w2])

    def box(n, centre):
        return centre + rng.uniform(-1, 1, (n, 3)) * [2.0, 0.9, 0.7]

    R_ego, t_ego = _rot(np.deg2rad(2.0)), np.array([0.8, 0.1, 0.0])  # sensor 1 -> sensor 2 of the world
    to2 = lambda p: (p - t_ego) @ R_ego  # noqa: E731 - a point of scan 1's frame seen from sensor 2
    c0, c1 = np.array([6.0, -4.0, -0.9]), np.array([-5.0, 5.0, -0.9])
    move = np.array([0.0, 1.5, 0.0])
    s1 = [world(3000), box(400, c0), box(300, c1)]
    s2 = [world(3000), box(400, c0 + move), box(300, c1)] if resample else [s1[0], s1[1] + move, s1[2]]
    p1 = np.concatenate(s1)
    p2 = to2(np.concatenate(s2))
    truth = np.concatenate([to2(s1[0]), to2(s1[1] + move), to2(s1[2])]) - p1
    moving = np.r_[np.zeros(len(s1[0]), bool), np.ones(len(s1[1]), bool), np.zeros(len(s1[2]), bool)]
    return p1, rng.permutation(p2), truth, moving


@pytest.mark.parametrize("resample", [False, True], ids=["same-points", "scan-2-sampled-anew"])
def test_refinement_recovers_the_ego_and_object_motions_from_a_noisy_flow(resample):
    rng = np.random.default_rng(0)
    p1, p2, truth, moving = _scene(rng, resample)
    noisy = truth + rng.normal(0, 0.25, truth.shape)
    got, info = refine_flow(p1, p2, noisy)
    err = np.linalg.norm(got - truth, axis=1)
    before = np.linalg.norm(noisy - truth, axis=1)
    tol = 0.02 if not resample else 0.12  # a surface sampled anew: ICP pairs points a spacing apart
    assert np.median(err[~moving]) < tol and err[~moving].mean() < 0.25 * before[~moving].mean()
    assert np.median(err[moving]) < 2 * tol + 0.05  # the moving box as one rigid group
    assert info.static >= 0.9 * (~moving).sum() and info.groups >= 1
    assert info.ego_translation == pytest.approx(np.linalg.norm([0.8, 0.1]), abs=0.1)


def test_refinement_keeps_a_flow_already_right_and_names_bad_input():
    rng = np.random.default_rng(1)
    p1, p2, truth, _ = _scene(rng, False)
    got, _ = refine_flow(p1, p2, truth)
    assert np.abs(got - truth).max() < 1e-3
    holes = truth.copy()
    holes[::7] = np.nan  # points of a tile the network did not run: the static motion fills them
    got, _ = refine_flow(p1, p2, holes)
    assert np.isfinite(got).all() and np.median(np.abs(got - truth)[::7]) < 1e-3
    with pytest.raises(ValueError, match=r"p1 \(N, 3\), p2 \(M, 3\) and flow \(N, 3\)"):
        refine_flow(p1, p2, truth[:-1])
    with pytest.raises(ValueError, match="at least 3 points in each scan"):
        refine_flow(p1[:2], p2, truth[:2])


def test_icp_from_a_given_motion():
    rng = np.random.default_rng(2)
    src = torch.from_numpy(rng.uniform(-5, 5, (500, 3)))
    R, t = torch.from_numpy(_rot(0.3)), torch.tensor([2.0, -1.0, 0.5], dtype=torch.float64)
    dst = src @ R.T + t
    R0, t0 = icp(src, dst, max_dist=0.5)  # from the identity, 2 m away: no pair within reach
    assert not torch.allclose(t0, t, atol=0.1)
    R1, t1 = icp(src, dst, max_dist=0.5, init=(R, t + 0.05))  # from near the answer: the answer
    assert torch.allclose(R1, R, atol=1e-6) and torch.allclose(t1, t, atol=1e-6)


@pytest.mark.slow
def test_predict_refine_through_the_cli(tmp_path, capsys):
    """``predict --refine``: the refined flow is ``flow`` (the static world within centimetres of
    its true motion, whatever an untrained network said), the network's own ``flow_network``;
    ``predict --stream --refine`` likewise per window; a network that is not a two-frame
    scene-flow one is refused by name."""
    from meteornet.cli import main

    from .helpers import tiny_run

    ck = tiny_run("flow", tmp_path / "run", "model.name=flownet3d", "num_frames=2")
    p1, p2, truth, moving = _scene(np.random.default_rng(3), False)
    np.save(tmp_path / "f0.npy", p1.astype(np.float32))
    np.save(tmp_path / "f1.npy", p2.astype(np.float32))
    frames = [str(tmp_path / "f0.npy"), str(tmp_path / "f1.npy")]
    assert main(["predict", "--checkpoint", str(ck), "--input", *frames, "--output", str(tmp_path / "o.npz"), "--refine"]) == 0
    out = np.load(tmp_path / "o.npz")
    err = np.linalg.norm(out["flow"] - truth, axis=1)
    assert np.median(err[~moving]) < 0.05 and np.quantile(err[~moving], 0.9) < 0.1, np.quantile(err[~moving], [0.5, 0.9])
    assert int(out["refine_static"]) > 0
    assert not np.allclose(out["flow_network"], out["flow"])
    capsys.readouterr()
    seg = tiny_run("seg", tmp_path / "seg")
    assert main(["predict", "--checkpoint", str(seg), "--input", *frames, "--output", str(tmp_path / "s.npz"), "--refine"]) == 1
    assert "refine applies to two-frame scene-flow networks" in capsys.readouterr().err
    # a recording: every two-frame window refined, the network's own kept
    rec = tmp_path / "rec"
    rec.mkdir()
    for i, p in enumerate((p1, p2)):
        np.save(rec / f"{i:06d}.npy", p.astype(np.float32))
    assert main(["predict", "--stream", "--checkpoint", str(ck), "--input", str(rec), "--output",
                 str(tmp_path / "st.npz"), "--refine"]) == 0
    st = np.load(tmp_path / "st.npz")
    i = int(st["frames"][0])
    err = np.linalg.norm(st[f"flow_{i}"] - truth, axis=1)
    assert np.median(err[~moving]) < 0.05 and f"flow_network_{i}" in st.files
    assert main(["show", "--checkpoint", str(ck), "--input", str(rec), "--refine", "--output", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 0
    assert main(["show", "--checkpoint", str(ck), "--refine", "--output", str(tmp_path / "x.png")]) == 1
    assert "--refine applies with --input" in capsys.readouterr().err
