import numpy as np
import pytest

from meteornet.data.real.kitti import (
    oxts_poses,
    point_labels,
    points_in_box,
    read_calib,
    read_labels,
    read_velodyne,
    to_frame,
    velo_to_rect,
)

CALIB = """P0: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0
P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03
R0_rect: 1 0 0 0 1 0 0 0 1
Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0
Tr_imu_to_velo: 1 0 0 -0.8 0 1 0 0.3 0 0 1 -0.8
"""


def test_calibration_and_velodyne(tmp_path):
    (tmp_path / "c.txt").write_text(CALIB)
    c = read_calib(tmp_path / "c.txt")
    assert c["Tr_velo_to_cam"].shape == (3, 4) and c["P2"].shape == (3, 4)
    pts = np.array([[10.0, 2.0, -1.0, 0.5]], np.float32)  # 10 m ahead, 2 m left, 1 m down (Velodyne x, y, z)
    pts.tofile(tmp_path / "v.bin")
    v = read_velodyne(tmp_path / "v.bin")
    np.testing.assert_array_equal(v, pts)
    # camera: x right = -y_velo, y down = -z_velo, z forward = x_velo
    np.testing.assert_allclose(velo_to_rect(v, c), [[-2.0, 1.0, 10.0]])
    (tmp_path / "bad.txt").write_text("R0_rect: 1 0 0\n")
    with pytest.raises(ValueError, match=r"bad\.txt: R0_rect has 3 values, expected 9"):
        read_calib(tmp_path / "bad.txt")
    np.zeros(5, np.float32).tofile(tmp_path / "bad.bin")
    with pytest.raises(ValueError, match="not a multiple of 4"):
        read_velodyne(tmp_path / "bad.bin")


def test_box_membership_and_labels(tmp_path):
    (tmp_path / "l.txt").write_text(
        "Car 0.00 0 -1.57 100 100 200 200 1.5 1.6 4.0 2.0 1.7 10.0 1.5708\n"
        "Pedestrian 0.00 0 0.0 10 10 20 20 1.8 0.6 0.8 -3.0 1.7 8.0 0.0\n"
        "Van 0.00 0 0.0 10 10 20 20 2.0 2.0 5.0 6.0 1.7 20.0 0.0\n"
    )
    objs = read_labels(tmp_path / "l.txt")
    assert [o["type"] for o in objs] == ["Car", "Pedestrian", "Van"]
    # the car (h 1.5, w 1.6, l 4.0) at (2, 1.7, 10), bottom at y = 1.7, turned 90 degrees: its length runs along z
    inside = np.array([[2.0, 1.0, 11.8]])  # 1.8 m along z from its centre: inside (half length 2)
    outside = np.array([[3.5, 1.0, 10.0]])  # 1.5 m along x: outside (half width 0.8)
    assert points_in_box(inside, objs[0])[0] and not points_in_box(outside, objs[0])[0]
    above = np.array([[2.0, 0.1, 10.0]])  # above the roof (y from 0.2 to 1.7)
    assert not points_in_box(above, objs[0])[0]
    pts = np.array([[2.0, 1.0, 11.8], [-3.0, 1.0, 8.0], [6.0, 1.0, 20.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(point_labels(pts, objs), [1, 2, 0, 0])  # a Van stays background
    (tmp_path / "short.txt").write_text("Car 0 0 0\n")
    with pytest.raises(ValueError, match=r"short\.txt:1: a label line has 15 fields"):
        read_labels(tmp_path / "short.txt")


def test_oxts_poses_and_ego_motion():
    lat0, lon0 = 49.0, 8.4
    # frame 1: 10 m east (along +x in the devkit's Mercator frame) and turned 90 degrees left
    dlon = 10.0 / (np.cos(np.deg2rad(lat0)) * np.pi * 6378137.0 / 180.0)
    oxts = np.array([[lat0, lon0, 110.0, 0, 0, 0], [lat0, lon0 + dlon, 110.0, 0, 0, np.pi / 2]])
    poses = oxts_poses(oxts)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(poses[1][:3, 3], [10.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(poses[1][:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-9)
    # a static world point seen from frame 1, moved into frame 0's coordinates, is where frame 0 sees it
    imu_to_velo = np.array([[1, 0, 0, -0.8], [0, 1, 0, 0.3], [0, 0, 1, -0.8]], float)
    T = np.eye(4)
    T[:3] = imu_to_velo
    world = np.array([15.0, 4.0, 1.0, 1.0])  # in the world (= frame 0 IMU) frame
    in_velo0 = (T @ world)[:3]
    in_velo1 = (T @ np.linalg.inv(poses[1]) @ world)[:3]
    np.testing.assert_allclose(to_frame(in_velo1[None], poses[1], poses[0], imu_to_velo)[0], in_velo0, atol=1e-9)
    with pytest.raises(ValueError, match=r"OXTS rows must be \(T, >= 6\)"):
        oxts_poses(np.zeros((3, 4)))


def _kitti_fixture(root):
    from pathlib import Path

    root = Path(root)
    obj = root / "object" / "training"
    for sub in ("velodyne", "calib", "label_2"):
        (obj / sub).mkdir(parents=True)
    (root / "devkit" / "mapping").mkdir(parents=True)
    drive = root / "raw" / "2011_09_26" / "2011_09_26_drive_0001_sync"
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    (drive / "oxts" / "data").mkdir(parents=True)
    lat0, lon0 = 49.0, 8.4
    dlon = 1.0 / (np.cos(np.deg2rad(lat0)) * np.pi * 6378137.0 / 180.0)  # 1 m east per frame
    t = np.array([-0.8, 0.3, -0.8])
    world = np.array([[20.0, 3.0, 0.0], [12.0, -2.0, 0.5]])  # static points in frame 0's IMU frame
    for f in range(4):
        oxts = [lat0, lon0 + f * dlon, 110.0, 0.0, 0.0, 0.0] + [0.0] * 24
        (drive / "oxts" / "data" / f"{f:010d}.txt").write_text(" ".join(map(str, oxts)))
        velo = world - np.array([f, 0.0, 0.0]) + t
        np.concatenate([velo, np.zeros((2, 1))], 1).astype("<f4").tofile(drive / "velodyne_points" / "data" / f"{f:010d}.bin")
    (root / "devkit" / "mapping" / "train_mapping.txt").write_text(
        "2011_09_26 2011_09_26_drive_0001_sync 0000000003\n2011_09_26 2011_09_26_drive_0001_sync 0000000001\n")
    (root / "devkit" / "mapping" / "train_rand.txt").write_text("1,2\n")
    for i, f in enumerate((3, 1)):  # object frame i is raw frame f
        velo = np.concatenate([world - np.array([f, 0.0, 0.0]) + t, [[10.0, -2.0, -1.0]]])  # + a point on a car
        np.concatenate([velo, np.zeros((3, 1))], 1).astype("<f4").tofile(obj / "velodyne" / f"{i:06d}.bin")
        (obj / "calib" / f"{i:06d}.txt").write_text(CALIB)
        # the car in camera coordinates: Velodyne (10, -2, -1) -> camera (2, 1, 10); box bottom at y = 1.7
        (obj / "label_2" / f"{i:06d}.txt").write_text("Car 0.00 0 0 0 0 1 1 1.5 1.6 4.0 2.0 1.7 10.0 0.0\n")
    return root, world, t


def test_prepare_kitti_seg_with_past_frames(tmp_path):
    from meteornet.data.real.kitti_prepare import prepare_kitti_seg

    root, world, t = _kitti_fixture(tmp_path / "kitti")
    s = prepare_kitti_seg(root, tmp_path / "out", workers=1, progress=False, num_frames=3)
    assert sorted(s.written) == ["000000.bin", "000001.bin"] and not s.failed
    with np.load(tmp_path / "out" / "000000.npz") as z:
        sizes, pts, labels = z["frame_sizes"], z["points"], z["labels"]
    assert sizes.tolist() == [2, 2, 3]  # raw frames 1, 2 (2 points each), then the labelled frame 3
    np.testing.assert_array_equal(labels, [0, 0, 1])
    here = world - np.array([3.0, 0.0, 0.0]) + t  # the static points as the labelled frame sees them
    np.testing.assert_allclose(pts[:2], here, atol=1e-4)  # ego motion removed from the past frames
    np.testing.assert_allclose(pts[2:4], here, atol=1e-4)
    with np.load(tmp_path / "out" / "000001.npz") as z:  # raw frame 1: frames 0, 0 (the drive start repeats), 1
        assert z["frame_sizes"].tolist() == [2, 2, 3]
    one = prepare_kitti_seg(root, tmp_path / "single", workers=1, progress=False)
    assert len(one.written) == 2
    with np.load(tmp_path / "single" / "000001.npz") as z:
        assert z["frame_sizes"].tolist() == [3]


def _with_splits(root):
    (root / "ImageSets").mkdir()
    (root / "ImageSets" / "train.txt").write_text("0\n")
    (root / "ImageSets" / "val.txt").write_text("000001\n")


def test_camera_view_keeps_only_points_the_labels_cover(tmp_path):
    from meteornet.data.real.kitti import read_calib
    from meteornet.data.real.kitti_prepare import in_camera_view, png_size

    (tmp_path / "c.txt").write_text(CALIB)
    calib = read_calib(tmp_path / "c.txt")
    velo = np.array([[10.0, 0.0, 0.0],     # straight ahead: u = 609.6 + 44.86/10
                     [-10.0, 0.0, 0.0],    # behind the car
                     [10.0, -20.0, 0.0],   # far right: u = 721.5 * 20 / 10 + 609.6 > 1242
                     [10.0, 0.0, 3.0]])    # above: v = 172.9 - 721.5 * 0.3 < 0
    np.testing.assert_array_equal(in_camera_view(velo, calib, (1242, 375)), [True, False, False, False])
    png = b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\rIHDR" + (1224).to_bytes(4, "big") + (370).to_bytes(4, "big") + b"\x08\x02"
    (tmp_path / "i.png").write_bytes(png)
    assert png_size(tmp_path / "i.png") == (1224, 370)
    (tmp_path / "bad.png").write_bytes(b"GIF89a" + b"\x00" * 30)
    with pytest.raises(ValueError, match="bad.png is not a PNG"):
        png_size(tmp_path / "bad.png")


def test_prepare_drops_points_out_of_view_in_every_frame(tmp_path):
    from meteornet.data.real.kitti_prepare import prepare_kitti_seg

    root, world, t = _kitti_fixture(tmp_path / "kitti")
    velo_dir = root / "object" / "training" / "velodyne"
    pts = np.fromfile(velo_dir / "000000.bin", "<f4").reshape(-1, 4)
    np.concatenate([pts, [[-15.0, 0.0, 0.0, 0.0]]]).astype("<f4").tofile(velo_dir / "000000.bin")  # behind the car
    kept = prepare_kitti_seg(root, tmp_path / "fov", workers=1, progress=False, num_frames=2)
    allp = prepare_kitti_seg(root, tmp_path / "all", workers=1, progress=False, num_frames=2, fov=False)
    assert not kept.failed and not allp.failed
    with np.load(tmp_path / "fov" / "000000.npz") as a, np.load(tmp_path / "all" / "000000.npz") as b:
        assert a["frame_sizes"].tolist() == [2, 3] and b["frame_sizes"].tolist() == [2, 4]
        np.testing.assert_array_equal(a["labels"], [0, 0, 1])


def test_kitti_seg_loader_check_and_train_through_the_cli(tmp_path, capsys):
    import json

    import torch

    from meteornet.cli import main
    from meteornet.data.real.kitti import KITTISeg
    from meteornet.data.real.kitti_prepare import check_kitti_seg

    root, world, t = _kitti_fixture(tmp_path / "kitti")
    _with_splits(root)
    out = tmp_path / "prepared"
    assert main(["data", "prepare", "kitti_seg", "--raw", str(root), "--out", str(out), "--frames", "3", "--workers", "1"]) == 0
    assert (out / "ImageSets" / "val.txt").read_text() == "000001\n"
    assert check_kitti_seg(out) == []
    ds = KITTISeg(out, "train", num_frames=2, num_points=8)
    item = ds[0]
    assert item["points"].shape == (2, 8, 3) and item["labels"].shape == (2, 8)
    assert (item["labels"][0] == -1).all()  # past frames carry no labels
    last = {tuple(np.round(p, 4)) for p in item["points"][1].tolist()}
    car = (10.0, -2.0, -1.0)  # the car point of the labelled frame (Velodyne coordinates)
    for p, lab in zip(item["points"][1].tolist(), item["labels"][1].tolist()):
        assert lab == (1 if np.allclose(p, car, atol=1e-4) else 0)
    assert any(np.allclose(p, car, atol=1e-4) for p in last)
    assert torch.equal(ds[0]["points"], item["points"])  # deterministic resampling
    with pytest.raises(ValueError, match="holds 3 frame"):
        KITTISeg(out, "train", num_frames=4, num_points=8)[0]

    run = tmp_path / "run"
    rc = main(["train", "--preset", "kitti-seg-2f-direct", "--out", str(run), f"data.root={out}",
               "data.params.num_points=32", "model.npoints=[16,8,4,2]", "train.epochs=1", "train.batch_size=1",
               "log.progress=never", "log.tensorboard=false"])
    assert rc == 0
    res = json.loads((run / "results.json").read_text())
    assert res["split"] == "val" and len(res["metrics"]["iou"]) == 3 and 0 <= res["metrics"]["miou"] <= 1

    # damage: a missing list entry, wrong keys, labels out of range, NaN
    (out / "ImageSets" / "train.txt").write_text("0\n7\n")
    np.savez(out / "000002.npz", pts=np.zeros((3, 3)))
    with np.load(out / "000001.npz") as z:
        d = dict(z)
    np.savez(out / "000003.npz", **{**d, "labels": d["labels"] + 5})
    d["points"] = d["points"].copy()
    d["points"][0, 0] = np.nan
    np.savez(out / "000004.npz", **d)
    problems = check_kitti_seg(out)
    text = "\n".join(problems)
    assert "train.txt: 1 listed frame(s) are not prepared: 000007" in text
    assert "000002.npz lacks key(s) points, frame_sizes, labels" in text
    assert "000003.npz: labels outside 0..2" in text
    assert "000004.npz: points hold NaN or inf" in text
    assert main(["data", "check", "kitti_seg", str(out)]) == 1
    assert "4 problem(s)" in capsys.readouterr().out
