import numpy as np
import pytest

from meteornet.data.kitti import (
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
    from meteornet.data.prepare import prepare_kitti_seg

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
