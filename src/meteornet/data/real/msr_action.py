"""MSRAction3D: raw depth videos -> point cloud videos -> clips for MeteorNet-cls.

Raw files ``aXX_sYY_eZZ_sdepth.bin`` (action XX = 1..20, subject YY = 1..10, take ZZ):
a little-endian uint32 header ``(frames, width, height)``, then one uint32 depth per pixel,
row-major, frame after frame; or, as some mirrors distribute the videos, a folder
``aXX_sYY_eZZ_sdepth/`` (or ``aXX_sYY_eZZ/``) of one 16-bit PNG depth map per frame (millimetres,
the same values), in name order. ``prepare`` back-projects every pixel with depth > 0 with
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

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

import os
import re
from pathlib import Path

import numpy as np
import torch

from ...utils.paths import need_dir
from .jobs import Summary, run_jobs
from .video_clips import VideoClips, frame_problems, read_depth_png, read_video, write_video  # noqa: F401 - read_video, write_video: this dataset's file format
from ..pipeline.sampling import point_rng, resample_indices
from ..params import known_params

FOCAL = 280.0
SCALE = 300.0
NAME = re.compile(r"^a(\d{2})_s(\d{2})_e(\d{2})_sdepth\.(bin|npz)$")
PNG_FOLDER = re.compile(r"^a(\d{2})_s(\d{2})_e(\d{2})(_sdepth)?$")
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


def read_depth_pngs(folder: str | os.PathLike) -> np.ndarray:
    """Depth video ``(frames, height, width)`` uint32 of a folder of 16-bit PNG depth maps (one per
    frame, name order); an 8-bit PNG (a picture of the depth, not the depth) is refused by name."""
    d = Path(folder)
    files = sorted(f for f in d.iterdir() if f.suffix.lower() == ".png")
    if not files:
        raise ValueError(f"{d}: no .png depth maps")
    frames = []
    for f in files:
        a = read_depth_png(f, "MSRAction3D").astype(np.uint32)
        if frames and a.shape != frames[0].shape:
            raise ValueError(f"{f}: {a.shape[1]} x {a.shape[0]}, the video's first frame {frames[0].shape[1]} x "
                             f"{frames[0].shape[0]}")
        frames.append(a)
    return np.stack(frames)


def backproject(depth: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` float32 of one depth frame ``(H, W)`` (pixels with depth > 0)."""
    H, W = depth.shape
    v, u = np.nonzero(depth)
    z = depth[v, u].astype(np.float64)
    x = (u - W / 2) / FOCAL * z
    y = (v - H / 2) / FOCAL * z
    return np.stack([x, y, z], 1).astype(np.float32)


def video_to_points(path: str | os.PathLike) -> list[np.ndarray]:
    depth = read_depth_pngs(path) if Path(path).is_dir() else read_depth_bin(path)
    return [backproject(f) for f in depth]


class MSRAction3D(VideoClips):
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
        self.lengths = [self._length(i) for i in range(len(self.files))]
        self.pad_short = bool(pad_short)
        self.index_map = [(v, t) for v, L in enumerate(self.lengths)
                          for t in range((max(L - num_frames, 0) if self.pad_short else L - num_frames) + 1)]
        #: videos shorter than a clip: no sample (the original), unless pad_short
        self.short_videos = [self.files[v].name for v, L in enumerate(self.lengths) if L < num_frames]
        if not self.index_map:
            raise ValueError(f"every video of {self.root} ({split}) is shorter than num_frames={num_frames}: no clip "
                             "(data.params.pad_short=true pads them)")

    def _clip(self, v: int, t: int, epoch: int | None) -> dict[str, torch.Tensor]:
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


# ----------------------------------------------------------------------------- prepare / check


def _msr_job(src: Path, dst: Path) -> None:
    from .msr_action import video_to_points, write_video

    frames = video_to_points(src)
    if not any(len(f) for f in frames):
        raise ValueError("every frame is empty (no pixel with depth > 0)")
    write_video(dst, frames)


def prepare_msr_action(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                       progress: bool | None = None) -> Summary:
    from .msr_action import NAME

    raw, out = Path(raw), Path(out)
    if not raw.is_dir():
        need_dir(raw, "raw folder")
    files = sorted(raw.iterdir())
    jobs, summary_skips = [], []
    from .msr_action import PNG_FOLDER

    for f in files:
        if f.suffix == ".bin" and NAME.match(f.name):
            jobs.append((f.name, out / (f.stem + ".npz"), _msr_job, (f, out / (f.stem + ".npz"))))
        elif f.is_dir() and PNG_FOLDER.match(f.name):  # a video as 16-bit PNG depth maps
            m = PNG_FOLDER.match(f.name)
            dst = out / f"a{m.group(1)}_s{m.group(2)}_e{m.group(3)}_sdepth.npz"
            jobs.append((f.name, dst, _msr_job, (f, dst)))
        elif f.is_file():
            summary_skips.append((f.name, "not an MSRAction3D depth video (aXX_sYY_eZZ_sdepth.bin)"))
    if not jobs:
        raise ValueError(f"{raw} holds no MSRAction3D depth videos (aXX_sYY_eZZ_sdepth.bin, or folders "
                         "aXX_sYY_eZZ_sdepth/ of 16-bit PNG depth maps)")
    out.mkdir(parents=True, exist_ok=True)
    s = run_jobs(jobs, workers, progress)
    s.skipped = summary_skips + s.skipped
    return s


def check_msr_action(root: str | os.PathLike, allow_pickle: bool = False) -> list[str]:
    """Problems of a prepared MSRAction3D folder, each naming its file (empty: all good)."""
    from .msr_action import (
        NAME,
        NUM_CLASSES,
        TEST_SUBJECTS,
        TRAIN_SUBJECTS,
        parse_name,
        read_video,
    )

    root = Path(root)
    if not root.is_dir():
        return [f"{root}: folder does not exist"]
    problems, pickled = [], []
    seen: dict[str, set[int]] = {"train": set(), "test": set()}
    files = sorted(f for f in root.iterdir() if f.suffix == ".npz" and not f.name.startswith("."))
    if not files:
        return [f"{root}: no prepared videos (aXX_sYY_eZZ_sdepth.npz)"]
    for f in files:
        if not NAME.match(f.name):
            problems.append(f"{f.name}: not an MSRAction3D name (aXX_sYY_eZZ_sdepth.npz)")
            continue
        action, subject, _ = parse_name(f.name)
        if not 1 <= action <= NUM_CLASSES:
            problems.append(f"{f.name}: action {action} outside 1..{NUM_CLASSES}")
        if subject not in TRAIN_SUBJECTS + TEST_SUBJECTS:
            problems.append(f"{f.name}: subject {subject} outside 1..10")
        try:
            frames = read_video(f, allow_pickle)
        except ValueError as e:
            if "holds pickled frames" in str(e):  # the original code's format: the loader reads it when allowed
                pickled.append(f.name)
                seen["train" if subject in TRAIN_SUBJECTS else "test"].add(action)
            else:
                problems.append(f"{f.name}: {e}")
            continue
        problems += frame_problems(f.name, frames)
        if not frames:
            continue
        seen["train" if subject in TRAIN_SUBJECTS else "test"].add(action)
    for split, actions in seen.items():
        missing = sorted(set(range(1, NUM_CLASSES + 1)) - actions)
        if missing:
            problems.append(f"{root}: the {split} split (subjects {'1-5' if split == 'train' else '6-10'}) has no video of action(s) {missing}")
    if pickled:
        problems.append(f"{root}: {len(pickled)} video(s) hold the original code's pickled point_clouds (e.g. {pickled[0]}): "
                        "the loader reads them with data.params.allow_pickle=true, and `meteornet data check msr_action "
                        f"{root} --allow-pickle` checks their contents (only for files you trust)")
    return problems


# ----------------------------------------------------------------------------- builder


def build_msr_action(cfg: "DataConfig", split: str, num_frames: int):
    """The ``msr_action`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .msr_action import TEST_SUBJECTS, TRAIN_SUBJECTS, MSRAction3D

    if not cfg.root:
        raise ValueError("msr_action needs data.root: a folder made by `meteornet data prepare msr_action`")
    params = known_params(cfg, {"num_points", "allow_pickle", "pad_short", "val_subjects"})
    val = tuple(params.pop("val_subjects", None) or ())
    if not set(val) <= set(TRAIN_SUBJECTS) or len(val) >= len(TRAIN_SUBJECTS):
        raise ValueError(f"data.params.val_subjects must be some of the training subjects {list(TRAIN_SUBJECTS)} "
                         f"(not all), got {list(val)}")
    if split == "val" and not val:
        raise ValueError("msr_action has no validation split (subjects 1-5 train, 6-10 test): data.params.val_subjects "
                         "holds out training subjects for one")
    subjects = {"train": tuple(s for s in TRAIN_SUBJECTS if s not in val), "val": val, "test": TEST_SUBJECTS}[split]
    return MSRAction3D(cfg.root, split, num_frames, seed=cfg.data_seed, subjects=subjects, **params)
