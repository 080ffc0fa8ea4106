"""``meteornet eval --labelled``: a scene-flow checkpoint scored on real labelled scans, the
Argoverse 2 pair of tests/data/real and KITTI LiDAR pairs in the weakly supervised rigid
scene-flow release's layout (written here from the same real pair: camera axes, field of view,
ground at y = -1.7 m), beside zero flow and the ego motion."""

import json

import numpy as np
import pytest

from meteornet.cli import main
from meteornet.engine.real_eval import CAMERA_TO_SENSOR, KITTI_SF_GROUND_Y, detect, read_kitti_sf

from .helpers import tiny_run

AV2 = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "real" / "av2_7fab2350"
pytest.importorskip("pyarrow")


@pytest.fixture(scope="module")
def flow_ckpt(tmp_path_factory):
    return tiny_run("flow", tmp_path_factory.mktemp("real_eval") / "run", "model.name=flownet3d", "num_frames=2")


def kitti_sf_pair(folder):
    """The AV2 pair in the KITTI LiDAR pairs' layout: camera axes (x right = -y, y up = z - 1.7,
    z forward = x), the front 90 degrees, float64, labels 10 (foreground) / 40 (background)."""
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair

    pair = read_av2_flow_pair(AV2)

    def cam(p):
        return np.stack([-p[:, 1], p[:, 2] - 1.7, p[:, 0]], 1).astype(np.float64)

    c1, c2, f = cam(pair.points1), cam(pair.points2), cam(pair.flow) + [0, 1.7, 0]
    v1, v2 = (c1[:, 2] > 0) & (np.abs(c1[:, 0]) < c1[:, 2]), (c2[:, 2] > 0) & (np.abs(c2[:, 0]) < c2[:, 2])
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / "000000.npz", pc1=c1[v1], pc2=c2[v2], flow=f[v1],
             sem_label_s=np.where(pair.classes[v1] > 0, 10, 40), pose_s=np.eye(4))
    return c1[v1], f[v1]


def test_the_kitti_pairs_are_read_in_sensor_axes_without_the_ground(tmp_path):
    c1, f = kitti_sf_pair(tmp_path / "kitti")
    assert detect(tmp_path / "kitti") == "kitti-sf" and detect(AV2) == "av2"
    p1, p2, gt = read_kitti_sf(tmp_path / "kitti" / "000000.npz")
    keep = c1[:, 1] > KITTI_SF_GROUND_Y
    np.testing.assert_allclose(p1, c1[keep] @ CAMERA_TO_SENSOR.T, atol=1e-4)
    assert (p1[:, 0] > 0).all() and (p1[:, 2] > KITTI_SF_GROUND_Y).all()  # ahead, above the cut (z up now)
    np.testing.assert_allclose(gt, f[keep] @ CAMERA_TO_SENSOR.T, atol=1e-4)
    with pytest.raises(ValueError, match="holds no labelled scans meteornet reads"):
        detect(tmp_path)


@pytest.mark.slow
def test_eval_labelled_scores_a_network_beside_the_baselines(flow_ckpt, tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["eval", "--checkpoint", str(flow_ckpt), "--labelled", str(AV2), "--output", str(out)]) == 0
    io = capsys.readouterr()
    assert "on 1 av2 scan(s) (av2_7fab2350)" in io.out and "run in tiles of" in io.err
    rows = {ln.split("|")[1].strip(): ln for ln in io.out.splitlines() if ln.startswith("| ") and "EPE" not in ln}
    assert set(rows) == {"network", "zero flow", "ego motion only"}
    got = json.loads(out.read_text())["rows"]
    from meteornet.data.real.argoverse2_flow import av2_flow_metrics, read_av2_flow_pair

    pair = read_av2_flow_pair(AV2)
    zero = av2_flow_metrics(np.zeros_like(pair.flow), pair)
    assert got["zero flow"]["epe3d"] == pytest.approx(zero["epe3d"]) and got["ego motion only"]["epe_background_static"] < 1e-4
    assert 0 < got["network"]["epe3d"] < 5  # a network's answer, not a squeezed sweep's tens of metres
    # the KITTI pairs: zero flow's EPE is the mean |flow| of the points above the ground cut
    c1, f = kitti_sf_pair(tmp_path / "kitti")
    assert main(["eval", "--checkpoint", str(flow_ckpt), "--labelled", str(tmp_path / "kitti"), "--output",
                 str(tmp_path / "k.json")]) == 0
    k = json.loads((tmp_path / "k.json").read_text())["rows"]
    keep = c1[:, 1] > KITTI_SF_GROUND_Y
    assert k["zero flow"]["epe3d"] == pytest.approx(np.linalg.norm(f[keep], axis=1).mean(), rel=1e-5)
    assert set(k) == {"network", "zero flow"} and np.isfinite(k["network"]["epe3d"])


@pytest.mark.slow
def test_eval_labelled_refine_measures_the_ego_motion_on_the_scans(flow_ckpt, tmp_path, capsys):
    """--refine: whatever an (untrained) network says, the static world of the real AV2 log gets
    the rigid motion ICP finds between the two sweeps: its background EPE falls far below zero
    flow's; the network's own row is unchanged."""
    out = tmp_path / "m.json"
    assert main(["eval", "--checkpoint", str(flow_ckpt), "--labelled", str(AV2), "--refine", "--output", str(out)]) == 0
    io = capsys.readouterr()
    assert "| network + refine |" in io.out and "refine: " in io.err and "rigid group(s)" in io.err
    rows = json.loads(out.read_text())["rows"]
    assert set(rows) == {"network", "network + refine", "zero flow", "ego motion only"}
    assert rows["network + refine"]["epe_background_static"] < 0.5 * rows["zero flow"]["epe_background_static"]
    assert main(["eval", "--checkpoint", str(flow_ckpt), "--labelled", str(AV2), "--output", str(tmp_path / "p.json")]) == 0
    assert json.loads((tmp_path / "p.json").read_text())["rows"]["network"] == rows["network"]
    capsys.readouterr()
    assert main(["eval", "--checkpoint", str(flow_ckpt), "--refine"]) == 1
    assert "--refine applies with --labelled" in capsys.readouterr().err


def test_eval_labelled_refuses_what_does_not_apply(flow_ckpt, tmp_path, capsys):
    assert main(["eval", "--checkpoint", str(flow_ckpt), "--labelled", str(AV2), "--split", "val"]) == 1
    assert "--split applies to the run's own dataset, not with --labelled" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(flow_ckpt), "--labelled", str(tmp_path / "none")]) == 1
    assert "--labelled" in capsys.readouterr().err
    seg = tiny_run("seg", tmp_path / "seg")
    assert main(["eval", "--checkpoint", str(seg), "--labelled", str(AV2)]) == 1
    assert "is a seg network; these labelled scans score scene flow" in capsys.readouterr().err


# ----------------------------------------------------------------------------- SemanticKITTI

SK = AV2.parent / "mmdet3d" / "semantickitti"
OUSTER = AV2.parent / "ouster_os0_10scans"


def _lidar_seg_checkpoint(path, *more):
    """An untrained network of the LiDAR streets' preset (SYNTHIA's 12 classes, intensity), with the
    training frames it records set as a 60 m street of 1,024 points (no ray-casting here)."""
    import torch

    from meteornet.config import as_run_config, resolve_config
    from meteornet.engine.build import build_model
    from meteornet.engine.checkpoint import save_checkpoint

    torch.manual_seed(0)
    cfg = resolve_config(preset="lidar-seg-quick", overrides=[f"out_dir={path.parent}", *more])
    save_checkpoint(path, model=build_model(as_run_config(cfg)), config=cfg, epoch=1, step=0,
                    extra={"inputs": {"points_per_frame": 1024, "span_m": [60.0, 60.0], "items": 4}})
    return path


def _sequence(root):
    """The real Ouster frames as a SemanticKITTI sequence: labels by height (road below -1 m,
    building above; an instance in the high bits), identity poses and calibration."""
    import shutil

    seq = root / "sequences" / "07"
    shutil.copytree(OUSTER / "velodyne", seq / "velodyne")
    (seq / "labels").mkdir()
    truth = {}
    for b in sorted((seq / "velodyne").glob("*.bin")):
        z = np.fromfile(b, "<f4").reshape(-1, 4)[:, 2]
        sem = np.where(z < -1.0, 40, 50).astype(np.uint32)
        (sem | (np.uint32(3) << 16)).astype("<u4").tofile(seq / "labels" / f"{b.stem}.label")
        truth[b.stem] = sem
    np.savetxt(seq / "poses.txt", np.tile(np.eye(4)[:3].reshape(1, 12), (10, 1)))
    (seq / "calib.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    return seq, truth


@pytest.mark.slow
def test_semantickitti_is_mapped_to_the_networks_classes_and_scored(tmp_path, capsys, monkeypatch):
    from meteornet.data.real.semantickitti import TO_SYNTHIA, class_map
    from meteornet.data.registry import class_names
    from meteornet.engine import real_seg

    ck = _lidar_seg_checkpoint(tmp_path / "seg.pt")
    classes = list(class_names("lidar_seg"))
    m = class_map(classes)
    assert classes[m[40]] == "road" and classes[m[44]] == "road" and classes[m[252]] == "car" and 0 not in m
    assert set(TO_SYNTHIA.values()) == set(classes) - {"traffic_light"}
    seq, truth = _sequence(tmp_path / "sk")
    assert detect(tmp_path / "sk") == "semantickitti"
    # the mechanism: a network that answers the truth scores 100 % on the classes present
    road, building = classes.index("road"), classes.index("building")
    seen = []

    def oracle(loaded, frames, rng, side):
        seen.append(len(frames))
        z = frames[-1][:, 2]
        return np.where(z < -1.0, road, building)

    monkeypatch.setattr(real_seg, "_newest_labels", oracle)
    out = tmp_path / "sk.json"
    assert main(["eval", "--checkpoint", str(ck), "--labelled", str(tmp_path / "sk"), "--output", str(out)]) == 0
    text = capsys.readouterr().out
    assert "on SemanticKITTI 07: 8 window(s)" in text and "| road | 40, 44 | 100.0 |" in text and "| building | 50 | 100.0 |" in text
    assert "mIoU over the shared classes present: 100.0 % (not in SemanticKITTI: traffic_light)" in text
    assert seen == [3] * 8
    r = json.loads(out.read_text())
    assert r["points"] == sum(len(truth[f"{k:06d}"]) for k in range(2, 10))  # every point of the newest frames
    monkeypatch.undo()
    # the network itself (untrained): every figure finite, on the real frames
    assert main(["eval", "--checkpoint", str(ck), "--labelled", str(seq)]) == 0
    assert "mIoU over the shared classes present:" in capsys.readouterr().out


def test_the_real_semantickitti_frame_scores_its_mapped_points(tmp_path, capsys):
    ck = _lidar_seg_checkpoint(tmp_path / "one.pt", "num_frames=1", "data.params.num_frames=1")
    assert main(["eval", "--checkpoint", str(ck), "--labelled", str(SK), "--output", str(tmp_path / "o.json")]) == 0
    r = json.loads((tmp_path / "o.json").read_text())
    # 50 points: ids 0 (2), 50 (25), 52 (1), 70 (17), 71 (3), 80 (2); 0 and 52 map to no class
    assert r["points"] == 47 and r["windows"] == 1 and r["scans"] == ["00"]
    ck3 = _lidar_seg_checkpoint(tmp_path / "three.pt")
    assert main(["eval", "--checkpoint", str(ck3), "--labelled", str(SK)]) == 1
    assert "no window of 3 consecutive frames" in capsys.readouterr().err
