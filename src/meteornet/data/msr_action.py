"""MSRAction3D: raw depth videos -> point cloud videos -> clips for MeteorNet-cls.

Raw files ``aXX_sYY_eZZ_sdepth.bin`` (action XX = 1..20, subject YY = 1..10, take ZZ):
a little-endian uint32 header ``(frames, width, height)``, then one uint32 depth per pixel,
row-major, frame after frame. ``prepare`` back-projects every pixel with depth > 0 with
focal length 280 and the principal point at the image centre (the original code's recipe):
``x = (u - W/2) / 280 * z``, ``y = (v - H/2) / 280 * z``, ``z = depth`` (u = column, v = row),
and writes one ``aXX_sYY_eZZ_sdepth.npz`` per video with ``points (sum N_t, 3)`` float32 and
``frame_sizes (T,)`` int64 (no pickled objects). The loader also reads the original code's
form, ``point_clouds`` = an object array of ``(N_t, 3)`` frames, which needs pickle
(``allow_pickle=True``): only for files you trust.

Loader (:class:`MSRAction3D`): coordinates / 300; every clip of ``num_frames`` frames at
stride 1 is a sample (a video shorter than ``num_frames`` gives none, as in the original;
``pad_short=True`` gives it one clip that repeats its last frame); each frame is resampled to ``num_points`` (drawn without replacement,
or all points repeated plus a random remainder when fewer; a function of (seed, video,
frame), and for training of the epoch too: a fresh subset every epoch as the original draws
on every read, ``data.resample: fixed`` keeps one); label = XX - 1
(20 classes); subjects 1-5 train, 6-10 test. Training scale augmentation U(0.9, 1.1) per
axis, one draw per clip, is ``data.augment: {scale: [0.9, 1.1]}``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch

from .io import naming_file

FOCAL = 280.0
SCALE = 300.0
NAME = re.compile(r"^a(\d{2})_s(\d{2})_e(\d{2})_sdepth\.(bin|npz)$")
TRAIN_SUBJECTS = (1, 2, 3, 4, 5)
TEST_SUBJECTS = (6, 7, 8, 9, 10)
NUM_CLASSES = 20


def parse_name(name: str) -> tuple[int, int, int]:
    """(action, subject, take) of ``aXX_sYY_eZZ_sdepth.{bin,npz}``."""
    m = NAME.match(name)
    if not m:
        raise ValueError(f"{name!r} is not an MSRAction3D file name (aXX_sYY_eZZ_sdepth.bin / .npz)")
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


def read_depth_bin(path: str | os.PathLike) -> np.ndarray:
    """Depth video ``(frames, height, width)`` uint32 of a raw ``.bin``; errors name the file."""
    p = Path(path)
    raw = p.read_bytes()
    if len(raw) < 12:
        raise ValueError(f"{p}: too short for the 12-byte header ({len(raw)} bytes)")
    frames, width, height = (int(v) for v in np.frombuffer(raw[:12], dtype="<u4"))
    need = 12 + 4 * frames * width * height
    if frames == 0 or width == 0 or height == 0:
        raise ValueError(f"{p}: header says {frames} frames of {width} x {height}")
    if len(raw) != need:
        raise ValueError(f"{p}: header says {frames} frames of {width} x {height} ({need} bytes), file has {len(raw)} bytes")
    return np.frombuffer(raw[12:], dtype="<u4").reshape(frames, height, width)


def backproject(depth: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` float32 of one depth frame ``(H, W)`` (pixels with depth > 0)."""
    H, W = depth.shape
    v, u = np.nonzero(depth)
    z = depth[v, u].astype(np.float64)
    x = (u - W / 2) / FOCAL * z
    y = (v - H / 2) / FOCAL * z
    return np.stack([x, y, z], 1).astype(np.float32)


def video_to_points(path: str | os.PathLike) -> list[np.ndarray]:
    return [backproject(f) for f in read_depth_bin(path)]


def write_video(path: Path, frames: list[np.ndarray]) -> None:
    from ..utils.atomic import atomic_savez

    sizes = np.array([len(f) for f in frames], dtype=np.int64)
    pts = np.concatenate(frames).astype(np.float32) if frames else np.zeros((0, 3), np.float32)
    atomic_savez(path, points=pts, frame_sizes=sizes)


def read_video(path: str | os.PathLike, allow_pickle: bool = False) -> list[np.ndarray]:
    """Frames ``[(N_t, 3)]`` of a prepared video: ours (``points`` + ``frame_sizes``) or the
    original's (``point_clouds`` object array; needs ``allow_pickle=True``)."""
    p = Path(path)
    with naming_file(p):
        try:
            with np.load(p, allow_pickle=allow_pickle) as z:
                if "points" in z.files and "frame_sizes" in z.files:
                    pts, sizes = z["points"], z["frame_sizes"]
                    if pts.ndim != 2 or pts.shape[1] != 3 or sizes.ndim != 1 or int(sizes.sum()) != len(pts) or (sizes < 0).any():
                        raise ValueError(f"{p}: points {pts.shape} do not match frame_sizes (sum {int(sizes.sum())})")
                    return np.split(pts.astype(np.float32), np.cumsum(sizes)[:-1])
                if "point_clouds" in z.files:
                    frames = list(z["point_clouds"])
                    return [np.asarray(f, dtype=np.float32).reshape(-1, 3) for f in frames]
                raise ValueError(f"{p} has neither points/frame_sizes nor point_clouds (keys: {', '.join(z.files)})")
        except ValueError as e:
            if "allow_pickle" in str(e):
                raise ValueError(f"{p} holds pickled frames (the original code's format): pass allow_pickle=True if you trust it") from None
            raise


def point_rng(seed: int, sample: int, frame: int, epoch: int | None = None) -> np.random.Generator:
    """The draw of one frame's point subset: a function of (seed, sample, frame), and of the
    epoch for the training split's fresh subset per epoch (``epoch=None``: the fixed subset
    that evaluation uses, the same on every read)."""
    key = [seed, sample, frame] if epoch is None else [seed, sample, frame, epoch, 0xE9]
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(key)))


def resample_indices(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k indices into n points: without replacement when n >= k, else every point
    repeated as many whole times as fit plus a random remainder (the original loader)."""
    if n == 0:
        raise ValueError("cannot sample points from an empty frame")
    if n >= k:
        return rng.choice(n, k, replace=False)
    reps = np.tile(np.arange(n), k // n)
    return np.concatenate([reps, rng.choice(n, k - len(reps), replace=False)])


class MSRAction3D(torch.utils.data.Dataset):
    """Clips of prepared MSRAction3D videos in ``root`` (see the module docstring).

    Items: ``points (num_frames, num_points, 3)`` float32, ``label``, ``sequence_id`` (the
    video's index), ``clip_start``."""

    def __init__(self, root: str | os.PathLike, split: str, num_frames: int, num_points: int = 2048, seed: int = 0,
                 subjects: tuple[int, ...] | None = None, allow_pickle: bool = False, pad_short: bool = False):
        if split not in ("train", "test", "val"):
            raise ValueError(f"split must be train, val or test, got {split!r}")
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"MSRAction3D folder {self.root} does not exist")
        if subjects is None:
            subjects = TRAIN_SUBJECTS if split == "train" else TEST_SUBJECTS
        files = sorted(f for f in self.root.iterdir() if NAME.match(f.name) and f.suffix == ".npz")
        self.files = [f for f in files if parse_name(f.name)[1] in subjects]
        if not self.files:
            raise ValueError(f"{self.root} holds no prepared videos of subjects {list(subjects)} (aXX_sYY_eZZ_sdepth.npz)")
        self.num_frames, self.num_points, self.seed, self.allow_pickle = num_frames, num_points, seed, allow_pickle
        self.labels = [parse_name(f.name)[0] - 1 for f in self.files]
        self._videos: dict[int, list[np.ndarray]] = {}
        self.lengths = [self._length(i) for i in range(len(self.files))]
        self.pad_short = bool(pad_short)
        self.index_map = [(v, t) for v, L in enumerate(self.lengths)
                          for t in range((max(L - num_frames, 0) if self.pad_short else L - num_frames) + 1)]
        #: videos shorter than a clip: no sample (the original), unless pad_short
        self.short_videos = [self.files[v].name for v, L in enumerate(self.lengths) if L < num_frames]
        if not self.index_map:
            raise ValueError(f"every video of {self.root} ({split}) is shorter than num_frames={num_frames}: no clip "
                             "(data.params.pad_short=true pads them)")

    def _length(self, i: int) -> int:
        with np.load(self.files[i], allow_pickle=self.allow_pickle) as z:
            if "frame_sizes" in z.files:
                return len(z["frame_sizes"])
        return len(self._video(i))

    def _video(self, i: int) -> list[np.ndarray]:
        if i not in self._videos:
            self._videos[i] = read_video(self.files[i], self.allow_pickle)
        return self._videos[i]

    def __len__(self) -> int:
        return len(self.index_map)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        return self.get_epoch(k, None)

    def get_epoch(self, k: int, epoch: int | None) -> dict[str, torch.Tensor]:
        """Clip ``k`` with the point subsets of ``epoch`` (None: the fixed ones)."""
        if not 0 <= k < len(self.index_map):
            raise IndexError(f"clip {k} out of range for {len(self.index_map)} clips")
        v, t = self.index_map[k]
        frames = self._video(v)
        out = []
        for f in range(t, t + self.num_frames):
            frame = frames[min(f, len(frames) - 1)]  # pad_short: a video shorter than a clip repeats its last frame
            if len(frame) == 0:
                raise ValueError(f"{self.files[v]}: frame {min(f, len(frames) - 1)} holds no points")
            rng = point_rng(self.seed, v, f, epoch)
            out.append(frame[resample_indices(len(frame), self.num_points, rng)])
        pts = torch.from_numpy(np.stack(out) / SCALE).float()
        return {"points": pts, "label": torch.tensor(self.labels[v]), "sequence_id": torch.tensor(v),
                "clip_start": torch.tensor(t)}

    def describe(self) -> dict:
        return {"root": str(self.root), "files": len(self.files), "num_frames": self.num_frames, "num_points": self.num_points,
                "pad_short": self.pad_short}
