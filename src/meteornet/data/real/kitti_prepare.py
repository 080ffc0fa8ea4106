"""KITTI segmentation's raw preparation and its check (``meteornet data prepare | check
kitti_seg``): the object benchmark's frames, with past frames from the raw drives through the
devkit's mapping and OXTS poses, labelled from the 3D boxes, cut to camera 2's view; the loader
and the file formats are :mod:`meteornet.data.real.kitti`'s."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...utils.paths import need_dir
from .jobs import Summary, run_jobs
from .kitti import (
    oxts_poses,
    point_labels,
    read_calib,
    read_labels,
    read_prepared,
    read_split,
    read_velodyne,
    to_frame,
    velo_to_rect,
)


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


IMAGE_SIZE = (1242, 375)  # the usual KITTI image (width, height), used when image_2 is absent


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG from its IHDR chunk (no image library needed)."""
    head = Path(path).read_bytes()[:24]
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a PNG file")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def in_camera_view(points_velo: np.ndarray, calib: dict[str, np.ndarray], size: tuple[int, int]) -> np.ndarray:
    """Mask of Velodyne points in front of camera 2 that project inside its image: the
    labels (``label_2``) only cover objects seen in that image, so points outside its view
    would be labelled background whatever they are."""
    rect = velo_to_rect(points_velo, calib)
    P = calib.get("P2")
    if P is None:
        raise ValueError("the calibration lacks P2 (camera 2's projection), needed to keep the points in view")
    uvw = np.concatenate([rect, np.ones((len(rect), 1))], 1) @ P.T
    z = uvw[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = uvw[:, 0] / z, uvw[:, 1] / z
    return (z > 0.1) & (u >= 0) & (u < size[0]) & (v >= 0) & (v < size[1])


def prepare_frame(root: Path, index: int, out: Path, num_frames: int, mapping: list | None, fov: bool = True) -> None:
    """One object-benchmark frame -> ``out``: ``points (sum N_t, 3)`` + ``frame_sizes (T,)``
    (oldest first, the last is the labelled frame; earlier frames from the raw drive, moved
    into the labelled frame's Velodyne coordinates with the OXTS poses), ``labels (N_T,)``.
    ``fov``: keep only the points in camera 2's view (:func:`in_camera_view`), in every frame
    (the past frames are already in the labelled frame's coordinates)."""
    from ...utils.atomic import atomic_savez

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
    if fov:
        img = obj / "image_2" / f"{name}.png"
        size = png_size(img) if img.exists() else IMAGE_SIZE
        keep = in_camera_view(pts, calib, size)
        labels = labels[keep]
        frames = [f[in_camera_view(f, calib, size)] for f in frames[:-1]] + [pts[keep]]
        if not keep.any():
            raise ValueError(f"no point of {name}.bin is in camera 2's view")
    sizes = np.array([len(f) for f in frames], dtype=np.int64)
    atomic_savez(out, points=np.concatenate(frames).astype(np.float32), frame_sizes=sizes, labels=labels)


# ----------------------------------------------------------------------------- prepare / check


def prepare_kitti_seg(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                      progress: bool | None = None, num_frames: int = 1, fov: bool = True) -> Summary:
    """``raw``: ``object/training/{velodyne,calib,label_2}`` (``image_2`` optional: its image
    sizes bound the camera view), for ``num_frames > 1`` also ``devkit/mapping/
    {train_mapping,train_rand}.txt`` and the raw drives ``raw/<date>/<drive>/
    {velodyne_points,oxts}/data``, and optionally ``ImageSets/{train,val}.txt`` (copied to the
    output). Writes ``<index>.npz`` per labelled frame (see
    :func:`meteornet.data.real.kitti.prepare_frame`)."""
    import shutil


    raw, out = need_dir(raw, "raw folder"), Path(out)
    velo = raw / "object" / "training" / "velodyne"
    if not velo.is_dir():
        raise FileNotFoundError(f"{velo} does not exist (expected the KITTI object benchmark under {raw})")
    mapping = read_mapping(raw / "devkit" / "mapping") if num_frames > 1 else None
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for f in sorted(velo.glob("*.bin")):
        i = int(f.stem)
        jobs.append((f.name, out / f"{f.stem}.npz", prepare_frame, (raw, i, out / f"{f.stem}.npz", num_frames, mapping, fov)))
    if not jobs:
        raise ValueError(f"{velo} holds no .bin files")
    s = run_jobs(jobs, workers, progress)
    for name in ("train.txt", "val.txt"):
        src, dst = raw / "ImageSets" / name, out / "ImageSets" / name
        if src.exists() and not dst.exists():
            dst.parent.mkdir(exist_ok=True)
            tmp = dst.with_name(f".{name}.tmp")
            shutil.copyfile(src, tmp)
            os.replace(tmp, dst)
    return s


def check_kitti_seg(root: str | os.PathLike) -> list[str]:
    """Problems of a prepared KITTI segmentation folder, each naming its file."""

    root = Path(root)
    if not root.is_dir():
        return [f"{root}: folder does not exist"]
    files = sorted(f for f in root.glob("*.npz") if f.stem.isdigit())
    if not files:
        return [f"{root}: no prepared frames (<index>.npz)"]
    problems, sizes = [], set()
    for f in files:
        try:
            frames, labels = read_prepared(f)
        except ValueError as e:
            problems.append(str(e) if str(e).startswith(str(f)) else f"{f}: {e}")
            continue
        sizes.add(len(frames))
        empty = [t for t, fr in enumerate(frames) if len(fr) == 0]
        if empty:
            problems.append(f"{f}: empty frame(s) {empty}")
    if len(sizes) > 1:
        problems.append(f"{root}: frames were prepared with different --frames ({sorted(sizes)} frames per file)")
    names = {f.stem for f in files}
    for split in ("train", "val"):
        lst = root / "ImageSets" / f"{split}.txt"
        if not lst.exists():
            problems.append(f"{lst}: missing (the {split} split list)")
            continue
        try:
            listed = read_split(lst)
        except ValueError as e:
            problems.append(str(e))
            continue
        missing = [n for n in listed if n not in names]
        if missing:
            problems.append(f"{lst}: {len(missing)} listed frame(s) are not prepared: {', '.join(missing[:5])}")
    return problems
