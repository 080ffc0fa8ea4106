"""Scene flow with the ego motion removed (``data.flow_ego: remove``): the training items' motion
taken out exactly, ICP's measurement of it on real scans, and the flow carried back."""

from pathlib import Path

import numpy as np
import pytest
import torch

from meteornet.data.pipeline.ego import remove_ego, rigid_from_flow
from meteornet.engine.ego import carried_back, flow_frames, measure_ego

AV2 = Path(__file__).resolve().parents[1] / "data" / "real" / "av2_7fab2350"


def _motion(rng, shift=2.0, yaw_deg=4.0) -> np.ndarray:
    a = np.radians(rng.uniform(-yaw_deg, yaw_deg))
    m = np.eye(4)
    m[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    m[:3, 3] = rng.uniform(-shift, shift, 3) * [1, 1, 0.05]
    return m


def _apply(m, p):
    return p @ m[:3, :3].T + m[:3, 3]


def test_rigid_from_flow_recovers_a_motion_and_never_a_reflection():
    rng = np.random.default_rng(0)
    for _ in range(5):
        m = _motion(rng)
        p = rng.normal(size=(200, 3)) * 10
        R, t = rigid_from_flow(p, _apply(m, p) - p)
        np.testing.assert_allclose(R, m[:3, :3], atol=1e-10)
        np.testing.assert_allclose(t, m[:3, 3], atol=1e-9)
    flat = np.c_[rng.normal(size=(50, 2)), np.zeros(50)]  # a plane: a reflection fits it as well
    R, _ = rigid_from_flow(flat, np.zeros_like(flat))
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_remove_ego_leaves_the_objects_motion_and_moves_the_second_frame():
    rng = np.random.default_rng(1)
    m = _motion(rng)
    p = rng.uniform(-20, 20, (300, 3))
    own = np.zeros_like(p)
    own[:40] = [1.5, -0.3, 0.0]  # a car's own motion, in the first frame's coordinates
    q_world = rng.uniform(-20, 20, (300, 3))  # the second sweep: other points, first frame's coordinates
    item = {"points": torch.tensor(np.stack([p, _apply(m, q_world)]), dtype=torch.float32),
            "flow": torch.tensor(_apply(m, p + own) - p, dtype=torch.float32),
            "ego_flow": torch.tensor(_apply(m, p) - p, dtype=torch.float32),
            "mask": torch.ones(300, dtype=torch.bool),
            "backward_flow": torch.tensor(np.stack([np.zeros_like(p), np.full_like(p, 0.1)]), dtype=torch.float32)}
    out = remove_ego(item)
    torch.testing.assert_close(out["points"][0], item["points"][0])
    torch.testing.assert_close(out["points"][1], torch.tensor(q_world, dtype=torch.float32), atol=2e-5, rtol=0)
    torch.testing.assert_close(out["flow"], torch.tensor(own, dtype=torch.float32), atol=2e-5, rtol=0)
    assert out["ego_flow"].abs().max() < 2e-5
    np.testing.assert_allclose(out["ego_motion"].numpy(), m, atol=1e-6)
    # where frame 1's points were a revolution earlier (frame 0's coordinates) has not moved
    prev = item["points"][1] + item["backward_flow"][1]
    torch.testing.assert_close(out["points"][1] + out["backward_flow"][1], prev, atol=2e-5, rtol=0)
    assert out["mask"] is item["mask"]
    with pytest.raises(ValueError, match="scene-flow items of 2 or 3 frames with ego_flow"):
        remove_ego({k: v for k, v in item.items() if k != "ego_flow"})
    with pytest.raises(ValueError, match=r"points \(3, 300, 3\)"):
        remove_ego({**item, "points": torch.zeros(3, 300, 3)})


def test_the_flow_is_carried_back_through_the_motion(monkeypatch):
    from meteornet.engine import ego

    rng = np.random.default_rng(2)
    m = _motion(rng)
    p1 = rng.uniform(-20, 20, (100, 3)).astype(np.float32)
    p2 = rng.uniform(-20, 20, (80, 4)).astype(np.float32)  # xyz + intensity
    monkeypatch.setattr(ego, "measure_ego", lambda a, b: m)  # the motion given, not measured
    (first, second), motion = flow_frames([p1, p2], 0)
    np.testing.assert_allclose(motion, m, atol=1e-12)
    assert first is p1 and np.array_equal(second[:, 3], p2[:, 3])
    np.testing.assert_allclose(_apply(m, second[:, :3].astype(np.float64)), p2[:, :3], atol=1e-4)
    own = rng.normal(size=(100, 3)).astype(np.float32)
    np.testing.assert_allclose(carried_back(p1, own, m), _apply(m, p1 + own.astype(np.float64)) - p1, atol=1e-4)
    np.testing.assert_allclose(carried_back(p1, np.zeros_like(p1), m), _apply(m, p1.astype(np.float64)) - p1, atol=1e-4)


@pytest.mark.slow  # ICP on whole real sweeps, a network on them, a ray-cast street
@pytest.mark.parametrize("speed", [0.0, 1.0, 2.0])
def test_icp_measures_the_motion_between_two_samplings_of_a_real_sweep(speed):
    """Two different quarters of the real Argoverse 2 sweep, the second moved by up to 2 m and 4
    degrees (20 m/s at 10 Hz): ICP from the identity finds the motion to centimetres."""
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair

    pts = read_av2_flow_pair(AV2).points1.astype(np.float64)
    rng = np.random.default_rng(3)
    m = _motion(rng, shift=speed, yaw_deg=2 * speed)
    m[:3, 3] = [speed, 0.1 * speed, 0.0] if speed else 0.0
    a, b = pts[0::2], pts[1::2]
    got = measure_ego(a, _apply(m, b))
    assert np.abs(got[:3, 3] - m[:3, 3]).max() < 0.03
    assert np.degrees(np.arccos(np.clip((np.trace(got[:3, :3].T @ m[:3, :3]) - 1) / 2, -1, 1))) < 0.2


@pytest.mark.slow  # ICP on whole real sweeps, a network on them, a ray-cast street
def test_icp_measures_the_real_pairs_ego_motion():
    """The two real Argoverse 2 sweeps: ICP's motion against the log's own (its poses)."""
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair

    pair = read_av2_flow_pair(AV2)
    got = measure_ego(pair.points1, pair.points2)
    assert np.abs(got[:3, 3] - pair.ego_motion[:3, 3]).max() < 0.02
    ego = pair.ego_flow()
    mine = carried_back(pair.points1, np.zeros_like(pair.points1), got)
    assert np.median(np.linalg.norm(mine - ego, axis=1)) < 0.02
    with pytest.raises(ValueError, match="3 points or more in each scan, got 2 and"):
        measure_ego(pair.points1[:2], pair.points2)


@pytest.mark.slow  # ICP on whole real sweeps, a network on them, a ray-cast street
def test_a_network_trained_without_the_ego_motion_answers_the_same_however_the_car_moved(tmp_path, capsys):
    """``predict`` of a network with ``data.flow_ego: remove`` on the real pair, and on the same pair
    with the second sweep moved by 1.5 m and 3 degrees more: ICP takes the motion out before the
    network runs, so the network sees the same frames and the two flows differ by that motion."""
    from meteornet.cli import main
    from meteornet.config import as_run_config, resolve_config
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair
    from meteornet.engine.build import build_model
    from meteornet.engine.checkpoint import save_checkpoint

    torch.manual_seed(0)  # the preset's network, untrained; the training frames it records set (no ray-casting)
    cfg = resolve_config(preset="lidar-flow-ego-2f", overrides=[f"out_dir={tmp_path / 'run'}"])
    ck = tmp_path / "ego.pt"
    save_checkpoint(ck, model=build_model(as_run_config(cfg)), config=cfg, epoch=1, step=0,
                    extra={"inputs": {"points_per_frame": 1024, "span_m": [50.0, 50.0], "items": 4}})
    pair = read_av2_flow_pair(AV2)
    near = [p[np.abs(p[:, :2]).max(1) < 25].astype(np.float32) for p in (pair.points1, pair.points2)]
    m = _motion(np.random.default_rng(5), shift=0.0, yaw_deg=0.0)
    a = np.radians(3.0)
    m[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    m[:3, 3] = [1.5, 0.2, 0.0]
    files = {"p1": near[0], "p2": near[1], "p2_moved": _apply(m, near[1].astype(np.float64)).astype(np.float32)}
    for k, v in files.items():
        np.save(tmp_path / f"{k}.npy", v)
    flows = []
    for second in ("p2", "p2_moved"):
        out = tmp_path / f"{second}.npz"
        assert main(["predict", "--checkpoint", str(ck), "--input", str(tmp_path / "p1.npy"), str(tmp_path / f"{second}.npy"),
                     "--output", str(out), "--ignore-extent"]) == 0
        with np.load(out) as z:
            flows.append((z["flow"], z["ego_motion"]))
    (f1, m1), (f2, m2) = flows
    np.testing.assert_allclose(m2, m @ m1, atol=5e-3)
    want = _apply(m, near[0] + f1.astype(np.float64)) - near[0]
    assert np.median(np.linalg.norm(f2 - want, axis=1)) < 0.01
    # a recording streamed window by window: the same ICP, network and carrying back as predict's
    rec = tmp_path / "rec"
    rec.mkdir()
    np.save(rec / "000000.npy", near[0])
    np.save(rec / "000001.npy", near[1])
    assert main(["predict", "--stream", "--checkpoint", str(ck), "--input", str(rec), "--output", str(tmp_path / "s.npz"),
                 "--ignore-extent"]) == 0
    assert "reused per frame: none: every window's frames moved into the reference frame's coordinates by ICP" in \
        capsys.readouterr().out
    with np.load(tmp_path / "s.npz") as z:
        np.testing.assert_allclose(z["ego_motion_1"], m1, atol=1e-9)
        np.testing.assert_allclose(z["flow_1"], f1, atol=1e-5)
        assert int(z["reference_1"]) == 0


@pytest.mark.slow  # ICP on whole real sweeps, a network on them, a ray-cast street
def test_lidar_flow_items_with_the_ego_motion_removed():
    """Through the registry (``data.flow_ego: remove``): the static world's residual flow is the
    rolling shutter's few centimetres, the moving objects keep their own motion, and the same
    street's flow with the motion kept is the residual carried back."""
    pytest.importorskip("trimesh")
    from meteornet.data.registry import build_dataset

    cfg = {"name": "lidar_flow", "val_size": 1, "params": {"num_frames": 2, "sensor": "vlp16", "num_points": 1024,
                                                             "slices": 4, "ego_speed": [15.0, 15.0]}}
    kept = build_dataset(cfg, "val", 2)[0]
    out = build_dataset({**cfg, "flow_ego": "remove"}, "val", 2)[0]
    static, moving = ~out["moving"], out["moving"]
    assert moving.any() and static.sum() > 500
    assert out["flow"][static].norm(dim=1).median() < 0.05 < kept["flow"][static].norm(dim=1).median()
    m = out["ego_motion"].numpy()
    p = kept["points"][0].double().numpy()
    np.testing.assert_allclose(carried_back(p, out["flow"].numpy(), m), kept["flow"].numpy(), atol=1e-4)
    with pytest.raises(ValueError, match="data.flow_ego: remove is for scene flow of 2 or 3 frames; this run has 4 frames"):
        build_dataset({**cfg, "flow_ego": "remove", "params": {**cfg["params"], "num_frames": 4}}, "val", 4)
    # three frames: the first frame's motion from the reference frame's static points' backward flow
    three = build_dataset({**cfg, "flow_ego": "remove", "params": {**cfg["params"], "num_frames": 3}}, "val", 3)[0]
    static = ~three["moving"]
    assert three["flow"][static].norm(dim=1).median() < 0.05
    assert three["backward_flow"][1][static].norm(dim=1).median() < 0.05 < kept["flow"][static].norm(dim=1).median()
    assert three["ego_motion_past"].shape == (4, 4)


@pytest.mark.slow  # ICP on real sweeps, a network on them
def test_a_segmentation_network_trained_on_aligned_frames_gets_a_recordings_frames_aligned(tmp_path, capsys, monkeypatch):
    """``lidar_seg`` networks learn on windows moved into the newest frame's coordinates; a recording
    has no poses, so ``predict`` and ``predict --stream`` align its frames by ICP: the network sees
    the same frames wherever the car was before (the older frames moved by 2 m and 1 m more), and
    the stream gives it what ``predict`` does."""
    from meteornet.cli import main
    from meteornet.config import as_run_config, resolve_config
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair
    from meteornet.engine import predict
    from meteornet.engine.build import build_model
    from meteornet.engine.checkpoint import save_checkpoint
    from meteornet.engine.ego import aligns_frames

    torch.manual_seed(0)
    cfg = resolve_config(preset="lidar-seg-quick", overrides=[f"out_dir={tmp_path / 'run'}", "model.in_channels=0",
                                                              "data.features=drop"])
    assert aligns_frames(as_run_config(cfg))
    assert not aligns_frames(as_run_config(resolve_config(preset="lidar-seg-quick", overrides=["data.params.ego_motion=keep"])))
    ck = tmp_path / "seg.pt"
    save_checkpoint(ck, model=build_model(as_run_config(cfg)), config=cfg, epoch=1, step=0,
                    extra={"inputs": {"points_per_frame": 1024, "span_m": [50.0, 50.0], "items": 4}})
    seen = []  # the frames the network is given, per run
    real_run = predict._Loaded.run
    monkeypatch.setattr(predict._Loaded, "run", lambda self, fs, *a, **k: seen.append([f.copy() for f in fs])
                        or real_run(self, fs, *a, **k))
    pair = read_av2_flow_pair(AV2)
    near = [p[np.abs(p[:, :2]).max(1) < 25].astype(np.float64) for p in (pair.points1, pair.points2)]
    frames = [near[0][0::2], near[1][0::2], near[1][1::2]]
    rng = np.random.default_rng(6)
    shifted = [_apply(_motion(rng, 2.0, 3.0), frames[0]), _apply(_motion(rng, 1.0, 2.0), frames[1]), frames[2]]
    for name, fs in (("same", frames), ("moved", shifted)):
        paths = []
        for t, f in enumerate(fs):
            paths.append(tmp_path / f"{name}{t}.npy")
            np.save(paths[-1], f.astype(np.float32))
        out = tmp_path / f"{name}.npz"
        assert main(["predict", "--checkpoint", str(ck), "--input", *map(str, paths), "--output", str(out),
                     "--ignore-extent"]) == 0
        with np.load(out) as z:
            assert z["labels"].shape == (len(frames[2]),)
            assert z["ego_motion_0"].shape == z["ego_motion_1"].shape == (4, 4)  # frames 0, 1 -> the newest
    (a, b) = seen
    np.testing.assert_array_equal(a[2], b[2])
    for t in (0, 1):  # the older frames, aligned, are where they were: to ICP's centimetre
        assert np.abs(a[t] - b[t]).max() < 0.03
        assert np.abs(a[t] - frames[t]).max() < 0.3  # (and moved by the log's own small motion only)
    rec = tmp_path / "rec"
    rec.mkdir()
    for t, f in enumerate(frames):
        np.save(rec / f"{t:06d}.npy", f.astype(np.float32))
    capsys.readouterr()
    assert main(["predict", "--stream", "--checkpoint", str(ck), "--input", str(rec), "--output", str(tmp_path / "s.npz"),
                 "--ignore-extent"]) == 0
    assert "moved into the newest frame's coordinates by ICP" in capsys.readouterr().out
    for t in range(3):
        np.testing.assert_allclose(seen[2][t], a[t], atol=1e-5)
    with np.load(tmp_path / "s.npz") as z, np.load(tmp_path / "same.npz") as p:
        np.testing.assert_array_equal(z["labels_2"], p["labels"])
        assert z["ego_motions_2"].shape == (2, 4, 4)


@pytest.mark.slow  # a network on ten real scans, ICP between them
def test_semantickitti_without_poses_is_aligned_by_icp_for_a_network_of_aligned_windows(tmp_path, capsys, monkeypatch):
    from meteornet.cli import main
    from meteornet.engine import real_seg

    from .test_real_eval import _lidar_seg_checkpoint, _sequence

    ck = _lidar_seg_checkpoint(tmp_path / "seg.pt")
    seq, _ = _sequence(tmp_path / "sk")
    (seq / "poses.txt").unlink()
    for k, b in enumerate(sorted((seq / "velodyne").glob("*.bin"))):  # as if the car drove 1 m a scan
        x = np.fromfile(b, "<f4").reshape(-1, 4)
        x[:, 0] -= 1.0 * k
        x.astype("<f4").tofile(b)
    seen = []
    real = real_seg._newest_labels
    monkeypatch.setattr(real_seg, "_newest_labels", lambda loaded, frames, rng, side: seen.append(frames)
                        or real(loaded, frames, rng, side))
    assert main(["eval", "--checkpoint", str(ck), "--labelled", str(tmp_path / "sk")]) == 0
    said = capsys.readouterr()
    assert "no poses.txt: ICP aligns the frames of each window (into the newest's coordinates)" in said.out + said.err
    assert len(seen) == 8  # ten scans, windows of three
    from meteornet.engine.ego import into_newest

    for frames in seen[:2]:  # what the network saw is aligned already (ICP finds no motion left; 1 m without it)
        again = into_newest(frames)[0]
        for f, g in zip(frames, again):
            assert np.abs(f - g).max() < 0.03


def test_a_stream_of_a_network_trained_without_the_ego_motion_is_refused_by_name(tmp_path):
    from meteornet.config import as_run_config, resolve_config
    from meteornet.engine.build import build_model
    from meteornet.engine.checkpoint import save_checkpoint
    from meteornet.stream import Stream

    for preset in ("lidar-flow-ego-2f", "lidar-seg-quick"):
        cfg = resolve_config(preset=preset, overrides=[f"out_dir={tmp_path / preset}"])
        ck = tmp_path / f"{preset}.pt"
        save_checkpoint(ck, model=build_model(as_run_config(cfg)), config=cfg, epoch=1, step=0)
        with pytest.raises(ValueError, match="trained on frames without the ego motion: a Stream would give it a "
                                             r"recording's frames as they are; meteornet.stream.predict.predict_stream"):
            Stream.from_checkpoint(ck)


def test_remove_ego_of_three_frames_takes_out_both_motions():
    """Three frames (MeteorNet-flow's): the next frame's motion from ``ego_flow``, the first frame's
    from the backward flow of the reference frame's static points; every frame lands in the
    reference frame's coordinates and the backward flows become the objects' own."""
    rng = np.random.default_rng(7)
    fwd, past = _motion(rng), _motion(rng)  # reference -> next, reference -> first
    p = rng.uniform(-20, 20, (300, 3))
    own = np.zeros_like(p)
    own[:40] = [1.5, -0.3, 0.0]
    moving = torch.zeros(300, dtype=torch.bool)
    moving[:40] = True
    w0, w2 = rng.uniform(-20, 20, (300, 3)), rng.uniform(-20, 20, (300, 3))  # frames 0 and 2, reference coordinates
    back_own = np.zeros_like(p)
    back_own[:40] = [-1.5, 0.3, 0.0]  # where the car was a frame earlier
    bf = np.stack([np.zeros_like(p), _apply(past, p + back_own) - p, _apply(past, w2 + 0.0) - _apply(fwd, w2)])
    # frame 2's backward flow: its points (fwd-moved) to where they were in frame 1's coordinates
    bf[2] = w2 - _apply(fwd, w2)
    item = {"points": torch.tensor(np.stack([_apply(past, w0), p, _apply(fwd, w2)]), dtype=torch.float32),
            "flow": torch.tensor(_apply(fwd, p + own) - p, dtype=torch.float32),
            "ego_flow": torch.tensor(_apply(fwd, p) - p, dtype=torch.float32),
            "mask": torch.ones(300, dtype=torch.bool), "moving": moving,
            "backward_flow": torch.tensor(bf, dtype=torch.float32)}
    out = remove_ego(item)
    for got, want in zip(out["points"], (w0, p, w2)):
        torch.testing.assert_close(got, torch.tensor(want, dtype=torch.float32), atol=3e-5, rtol=0)
    torch.testing.assert_close(out["flow"], torch.tensor(own, dtype=torch.float32), atol=3e-5, rtol=0)
    torch.testing.assert_close(out["backward_flow"][1], torch.tensor(back_own, dtype=torch.float32), atol=3e-5, rtol=0)
    assert out["backward_flow"][2].abs().max() < 3e-5 and out["backward_flow"][0].abs().max() == 0
    np.testing.assert_allclose(out["ego_motion"].numpy(), fwd, atol=1e-6)
    np.testing.assert_allclose(out["ego_motion_past"].numpy(), past, atol=1e-6)
    with pytest.raises(ValueError, match="of 3 frames, moving and backward_flow"):
        remove_ego({k: v for k, v in item.items() if k != "moving"})


@pytest.mark.slow  # ICP on real sweeps, a network on them
def test_a_three_frame_network_without_the_ego_motion_answers_the_same_however_the_car_moved(tmp_path):
    """MeteorNet-flow on 3 frames with ``data.flow_ego: remove``: ``predict`` moves the first and the
    last frame into the reference frame's coordinates by ICP, so moving them by metres more changes
    the flow only by the last frame's motion."""
    from meteornet.cli import main
    from meteornet.config import as_run_config, resolve_config
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair
    from meteornet.engine.build import build_model
    from meteornet.engine.checkpoint import save_checkpoint

    torch.manual_seed(0)
    cfg = resolve_config(preset="lidar-flow-quick", overrides=[f"out_dir={tmp_path / 'run'}", "model.in_channels=0",
                                                               "data.features=drop", "data.params.num_frames=3",
                                                               "data.flow_ego=remove"])
    ck = tmp_path / "ego3.pt"
    save_checkpoint(ck, model=build_model(as_run_config(cfg)), config=cfg, epoch=1, step=0,
                    extra={"inputs": {"points_per_frame": 1024, "span_m": [50.0, 50.0], "items": 4}})
    pair = read_av2_flow_pair(AV2)
    near = [p[np.abs(p[:, :2]).max(1) < 25].astype(np.float64) for p in (pair.points1, pair.points2)]
    frames = [near[0][1::2], near[0][0::2], near[1][0::2]]  # the reference frame: the first sweep
    rng = np.random.default_rng(8)
    m0, m2 = _motion(rng, 2.0, 3.0), _motion(rng, 1.5, 3.0)
    flows = []
    for name, fs in (("same", frames), ("moved", [_apply(m0, frames[0]), frames[1], _apply(m2, frames[2])])):
        paths = []
        for t, f in enumerate(fs):
            paths.append(tmp_path / f"{name}{t}.npy")
            np.save(paths[-1], f.astype(np.float32))
        assert main(["predict", "--checkpoint", str(ck), "--input", *map(str, paths), "--output",
                     str(tmp_path / f"{name}.npz"), "--ignore-extent"]) == 0
        with np.load(tmp_path / f"{name}.npz") as z:
            flows.append(z["flow"])
    want = _apply(m2, frames[1] + flows[0].astype(np.float64)) - frames[1]
    assert np.median(np.linalg.norm(flows[1] - want, axis=1)) < 0.01
