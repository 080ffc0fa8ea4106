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
