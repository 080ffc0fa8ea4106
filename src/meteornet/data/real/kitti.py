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

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

import os
from pathlib import Path

import numpy as np
import torch
from ..params import known_params, need_root

EARTH_RADIUS = 6378137.0  # the devkit's value (m)
CLASS_IDS = {"Car": 1, "Pedestrian": 2, "Cyclist": 2}
CLASSES = ("background", "car", "pedestrian_or_cyclist")


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    from ..formats.bin_layouts import refuse_other_format

    p = Path(path)
    refuse_other_format(p)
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


# ----------------------------------------------------------------------------- loader


def read_prepared(path: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames ``[(N_t, 3)]`` (oldest first) and the labels of the last frame of a prepared
    ``<index>.npz``; every inconsistency names the file."""
    from ..formats.point_files import naming_file

    with naming_file(path), np.load(path, allow_pickle=False) as z:
        missing = [k for k in ("points", "frame_sizes", "labels") if k not in z.files]
        if missing:
            raise ValueError(f"{path} lacks key(s) {', '.join(missing)} (it has {', '.join(z.files)})")
        pts, sizes, labels = z["points"], z["frame_sizes"], z["labels"]
    if pts.ndim != 2 or pts.shape[1] != 3 or sizes.ndim != 1 or len(sizes) == 0 or (sizes < 0).any() or int(sizes.sum()) != len(pts):
        raise ValueError(f"{path}: points {pts.shape} do not match frame_sizes {sizes.tolist()[:8]}")
    if labels.shape != (int(sizes[-1]),):
        raise ValueError(f"{path}: labels {labels.shape} do not match the labelled (last) frame's {int(sizes[-1])} points")
    if not np.isfinite(pts).all():
        raise ValueError(f"{path}: points hold NaN or inf")
    if len(labels) and (labels.min() < 0 or labels.max() >= len(CLASSES)):
        raise ValueError(f"{path}: labels outside 0..{len(CLASSES) - 1} ({', '.join(CLASSES)})")
    return np.split(pts.astype(np.float32), np.cumsum(sizes)[:-1]), labels.astype(np.int64)


def read_split(path: Path) -> list[str]:
    """Frame names (``000123``) of an ImageSets list (one index per line)."""
    names = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        v = line.strip()
        if not v:
            continue
        if not v.isdigit():
            raise ValueError(f"{path}:{n}: a split list holds one frame index per line, got {v[:30]!r}")
        names.append(f"{int(v):06d}")
    return names


class KITTISeg(torch.utils.data.Dataset):
    """Prepared KITTI segmentation frames (``meteornet data prepare kitti_seg``) of one split.

    Split lists: ``root/ImageSets/<split>.txt`` (the train / val lists of Frustum PointNet and
    3DOP, 3,712 / 3,769 frames; ``prepare`` copies ``<raw>/ImageSets`` when present), or
    ``split_file``. Items: ``points (T, num_points, 3)`` float32 in the labelled frame's
    Velodyne coordinates (oldest first, the last is the labelled frame), ``labels (T,
    num_points)`` int64 with 0 background, 1 car, 2 pedestrian / cyclist on the last frame and
    ``ignore_index`` on the earlier ones (they carry no labels), ``sequence_id``. Each frame is
    resampled to ``num_points`` as a function of (seed, sample, frame)."""

    def __init__(self, root: str | os.PathLike, split: str, num_frames: int, num_points: int = 16384, seed: int = 0,
                 split_file: str | os.PathLike | None = None, ignore_index: int = -1):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"KITTI segmentation folder {self.root} does not exist")
        if split_file is None:
            split_file = self.root / "ImageSets" / f"{'val' if split == 'test' else split}.txt"
            if not Path(split_file).exists():
                raise FileNotFoundError(f"{split_file} does not exist: put the KITTI train/val lists (ImageSets/train.txt, "
                                        "val.txt, e.g. from Frustum PointNet's kitti/image_sets) there or pass data.params.split_file")
        names = read_split(Path(split_file))
        self.files = [self.root / f"{n}.npz" for n in names]
        missing = [f.name for f in self.files if not f.exists()]
        if missing:
            raise FileNotFoundError(f"{len(missing)} frame(s) of {split_file} are not prepared in {self.root}: {', '.join(missing[:5])}")
        if not self.files:
            raise ValueError(f"{split_file} lists no frames")
        self.num_frames, self.num_points, self.seed, self.ignore_index = num_frames, num_points, seed, ignore_index

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.get_epoch(i, None)

    def get_epoch(self, i: int, epoch: int | None) -> dict[str, torch.Tensor]:
        """Sample ``i`` with the point subsets of ``epoch`` (None: the fixed ones)."""
        from ..pipeline.sampling import point_rng, resample_indices

        if not 0 <= i < len(self.files):
            raise IndexError(f"sample {i} out of range for {len(self.files)} samples")
        frames, labels = read_prepared(self.files[i])
        if len(frames) < self.num_frames:
            raise ValueError(f"{self.files[i]} holds {len(frames)} frame(s); num_frames={self.num_frames} needs "
                             f"`meteornet data prepare kitti_seg --frames {self.num_frames}`")
        frames = frames[len(frames) - self.num_frames :]
        pts, labs = [], []
        for t, f in enumerate(frames):
            if len(f) == 0:
                raise ValueError(f"{self.files[i]}: frame {t} holds no points")
            idx = resample_indices(len(f), self.num_points, point_rng(self.seed, i, t, epoch))
            pts.append(f[idx])
            last = t == self.num_frames - 1
            labs.append(labels[idx] if last else np.full(self.num_points, self.ignore_index, np.int64))
        return {"points": torch.from_numpy(np.stack(pts)), "labels": torch.from_numpy(np.stack(labs)),
                "sequence_id": torch.tensor(i)}

    def describe(self) -> dict:
        return {"class": "KITTISeg", "root": str(self.root), "files": len(self.files), "num_points": self.num_points}


# ----------------------------------------------------------------------------- builder


def build_kitti_seg(cfg: "DataConfig", split: str, num_frames: int):
    """The ``kitti_seg`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .kitti import KITTISeg

    if split == "test":
        raise ValueError("kitti_seg has no test split with labels: evaluate on val (the paper's protocol)")
    return KITTISeg(need_root(cfg), split, num_frames, seed=cfg.data_seed, ignore_index=cfg.ignore_index,
                    **known_params(cfg, {"num_points", "split_file"}))
