"""KITTI building blocks for segmentation (paper Sec. 5.2): calibration, object labels,
per-point labels from 3D boxes, and OXTS poses for removing ego motion.

* ``read_velodyne(path)``: ``(N, 4)`` float32 x, y, z, reflectance of a ``velodyne/*.bin``.
* ``read_calib(path)``: the object benchmark's ``calib/*.txt`` (``P0..P3``, ``R0_rect``,
  ``Tr_velo_to_cam``, ``Tr_imu_to_velo``) as arrays; ``velo_to_rect(points, calib)`` maps
  Velodyne points into the rectified camera frame, ``x_rect = R0_rect Tr_velo_to_cam x_velo``.
* ``read_labels(path)``: ``label_2/*.txt`` rows (type, truncation, occlusion, alpha, 2D box,
  dimensions h w l, location x y z of the bottom centre in rectified camera coordinates,
  rotation_y).
* ``point_labels(points_rect, objects)``: 0 background, 1 Car, 2 Pedestrian or Cyclist (the
  paper's three classes); a point belongs to a box when it lies inside it in the box's frame.
* ``oxts_poses(oxts)``: the devkit's ``convertOxtsToPose``: Mercator projection of latitude /
  longitude with the scale of the first frame, altitude, and roll / pitch / yaw, as 4 x 4
  IMU-to-world matrices relative to the first frame.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

EARTH_RADIUS = 6378137.0  # the devkit's value (m)
CLASS_IDS = {"Car": 1, "Pedestrian": 2, "Cyclist": 2}
CLASSES = ("background", "car", "pedestrian_or_cyclist")


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    p = Path(path)
    raw = np.fromfile(p, dtype="<f4")
    if raw.size % 4:
        raise ValueError(f"{p}: a Velodyne .bin holds float32 x4 per point; {raw.size} floats is not a multiple of 4")
    return raw.reshape(-1, 4)


def read_calib(path: str | os.PathLike) -> dict[str, np.ndarray]:
    p = Path(path)
    out: dict[str, np.ndarray] = {}
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        key, _, rest = line.partition(":")
        try:
            out[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            raise ValueError(f"{p}:{n}: not a calibration line: {line[:60]!r}") from None
    shapes = {"R0_rect": 9, "Tr_velo_to_cam": 12}
    for key, size in shapes.items():
        if key not in out:
            raise ValueError(f"{p} lacks {key}")
        if out[key].size != size:
            raise ValueError(f"{p}: {key} has {out[key].size} values, expected {size}")
    out["R0_rect"] = out["R0_rect"].reshape(3, 3)
    out["Tr_velo_to_cam"] = out["Tr_velo_to_cam"].reshape(3, 4)
    for key in ("P0", "P1", "P2", "P3", "Tr_imu_to_velo"):
        if key in out and out[key].size == 12:
            out[key] = out[key].reshape(3, 4)
    return out


def velo_to_rect(points: np.ndarray, calib: dict[str, np.ndarray]) -> np.ndarray:
    """``(N, 3)`` rectified camera coordinates of Velodyne points ``(N, >=3)``."""
    xyz1 = np.concatenate([points[:, :3].astype(np.float64), np.ones((len(points), 1))], 1)
    return (calib["R0_rect"] @ (calib["Tr_velo_to_cam"] @ xyz1.T)).T


def read_labels(path: str | os.PathLike) -> list[dict]:
    p = Path(path)
    objects = []
    for n, line in enumerate(p.read_text().splitlines(), 1):
        f = line.split()
        if not f:
            continue
        if len(f) < 15:
            raise ValueError(f"{p}:{n}: a label line has 15 fields (16 with a score), got {len(f)}")
        try:
            v = [float(x) for x in f[1:15]]
        except ValueError:
            raise ValueError(f"{p}:{n}: non-numeric field in {line[:60]!r}") from None
        objects.append({"type": f[0], "truncated": v[0], "occluded": int(v[1]), "alpha": v[2], "bbox": v[3:7],
                        "dimensions": v[7:10], "location": v[10:13], "rotation_y": v[13]})
    return objects


def points_in_box(points_rect: np.ndarray, obj: dict) -> np.ndarray:
    """Mask of points inside a label's 3D box (rectified camera frame: y points down, the
    location is the bottom centre, the box turns by rotation_y about the y axis)."""
    h, w, l = obj["dimensions"]
    x, y, z = obj["location"]
    ry = obj["rotation_y"]
    d = points_rect - np.array([x, y - h / 2, z])
    c, s = np.cos(ry), np.sin(ry)
    # into the box frame: the inverse of the rotation about y by ry
    bx = c * d[:, 0] - s * d[:, 2]
    bz = s * d[:, 0] + c * d[:, 2]
    return (np.abs(bx) <= l / 2) & (np.abs(d[:, 1]) <= h / 2) & (np.abs(bz) <= w / 2)


def point_labels(points_rect: np.ndarray, objects: list[dict]) -> np.ndarray:
    """int64 labels: 0 background, 1 Car, 2 Pedestrian / Cyclist; other object types
    (Van, Truck, Misc, DontCare, ...) stay background."""
    labels = np.zeros(len(points_rect), dtype=np.int64)
    for obj in objects:
        cls = CLASS_IDS.get(obj["type"])
        if cls is not None:
            labels[points_in_box(points_rect, obj)] = cls
    return labels


def _rot(roll: float, pitch: float, yaw: float) -> np.ndarray:
    rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    return rz @ ry @ rx


def oxts_poses(oxts: np.ndarray) -> np.ndarray:
    """``(T, 4, 4)`` IMU poses from OXTS rows ``(T, >=6)`` (lat, lon, alt, roll, pitch, yaw in
    degrees / metres / radians), relative to the first frame (the devkit's convertOxtsToPose)."""
    oxts = np.asarray(oxts, dtype=np.float64)
    if oxts.ndim != 2 or oxts.shape[1] < 6:
        raise ValueError(f"OXTS rows must be (T, >= 6), got {oxts.shape}")
    scale = np.cos(oxts[0, 0] * np.pi / 180.0)
    poses = np.zeros((len(oxts), 4, 4))
    for i, (lat, lon, alt, roll, pitch, yaw) in enumerate(oxts[:, :6]):
        t = np.array([scale * lon * np.pi * EARTH_RADIUS / 180.0,
                      scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0)), alt])
        poses[i, :3, :3] = _rot(roll, pitch, yaw)
        poses[i, :3, 3] = t
        poses[i, 3, 3] = 1.0
    return np.linalg.inv(poses[0]) @ poses


def to_frame(points_velo: np.ndarray, pose_src: np.ndarray, pose_dst: np.ndarray, imu_to_velo: np.ndarray) -> np.ndarray:
    """Velodyne points of a frame with IMU pose ``pose_src``, expressed in the Velodyne frame
    of the frame with pose ``pose_dst`` (removes the ego motion between them)."""
    T = np.eye(4)
    T[:3, :4] = imu_to_velo
    M = T @ np.linalg.inv(pose_dst) @ pose_src @ np.linalg.inv(T)
    xyz1 = np.concatenate([points_velo[:, :3], np.ones((len(points_velo), 1))], 1)
    return (M @ xyz1.T).T[:, :3]


# ----------------------------------------------------------------------------- prepare


def read_mapping(devkit: Path) -> list[tuple[str, str, int]]:
    """(date, drive, raw frame) of every object-benchmark training frame, in its index order,
    from the devkit's ``mapping/train_mapping.txt`` and ``mapping/train_rand.txt``."""
    mapping = [line.split() for line in (devkit / "train_mapping.txt").read_text().splitlines() if line.strip()]
    rand = [int(v) for v in (devkit / "train_rand.txt").read_text().replace("\n", "").split(",") if v.strip()]
    out = []
    for i, r in enumerate(rand):
        if not 1 <= r <= len(mapping):
            raise ValueError(f"{devkit / 'train_rand.txt'}: entry {i} = {r} is outside 1..{len(mapping)}")
        date, drive, frame = mapping[r - 1]
        out.append((date, drive, int(frame)))
    return out


def read_oxts(path: Path) -> np.ndarray:
    vals = np.array([float(v) for v in path.read_text().split()])
    if vals.size < 6:
        raise ValueError(f"{path}: an OXTS line has 30 values, got {vals.size}")
    return vals


def prepare_frame(root: Path, index: int, out: Path, num_frames: int, mapping: list | None) -> None:
    """One object-benchmark frame -> ``out``: ``points (sum N_t, 3)`` + ``frame_sizes (T,)``
    (oldest first, the last is the labelled frame; earlier frames from the raw drive, moved
    into the labelled frame's Velodyne coordinates with the OXTS poses), ``labels (N_T,)``."""
    from ..utils.atomic import atomic_savez

    obj = root / "object" / "training"
    name = f"{index:06d}"
    calib = read_calib(obj / "calib" / f"{name}.txt")
    pts = read_velodyne(obj / "velodyne" / f"{name}.bin")[:, :3].astype(np.float64)
    labels = point_labels(velo_to_rect(pts, calib), read_labels(obj / "label_2" / f"{name}.txt"))
    frames = [pts]
    if num_frames > 1:
        if mapping is None:
            raise ValueError("previous frames need devkit/mapping/train_mapping.txt and train_rand.txt")
        if "Tr_imu_to_velo" not in calib:
            raise ValueError(f"{obj / 'calib' / (name + '.txt')} lacks Tr_imu_to_velo")
        date, drive, f0 = mapping[index]
        drive_dir = root / "raw" / date / drive
        ids = [max(f0 - k, 0) for k in range(num_frames - 1, -1, -1)]  # a drive's start repeats its first frame
        poses = oxts_poses(np.stack([read_oxts(drive_dir / "oxts" / "data" / f"{i:010d}.txt") for i in ids]))
        frames = []
        for k, i in enumerate(ids[:-1]):
            velo = read_velodyne(drive_dir / "velodyne_points" / "data" / f"{i:010d}.bin")[:, :3].astype(np.float64)
            frames.append(to_frame(velo, poses[k], poses[-1], calib["Tr_imu_to_velo"]))
        frames.append(pts)
    sizes = np.array([len(f) for f in frames], dtype=np.int64)
    atomic_savez(out, points=np.concatenate(frames).astype(np.float32), frame_sizes=sizes, labels=labels)
