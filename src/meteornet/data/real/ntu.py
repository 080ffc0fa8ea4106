"""NTU RGB+D 60 / 120: masked depth maps -> point cloud videos -> clips for action recognition.

Raw layout (the dataset's ``nturgb+d_depth_masked``): one folder per video named
``SsssCcccPpppRrrrAaaa`` (setup, camera, performer, replication, action), holding one 16-bit PNG
per frame, ``MDepth-%08d.png``, 512 x 424, millimetres (0: no return, or masked out).

``prepare`` back-projects every pixel with depth > 0 as the released PSTNet / P4Transformer
preprocessing does (``scripts/depth2point4ntu.py`` and the loader's ``* 100``): matplotlib's
``imread`` reads a 16-bit PNG as ``value / 65535``, so the depth unit is ``100 / 65535`` of a
millimetre-count: ``z = d * 100 / 65535`` (1 m is 1.526), ``x = (u - 256) / 280 * z``,
``y = (v - 212) / 280 * z`` (focal 280, the principal point at the image centre, u = column,
v = row; the pixels in row-major order). One ``<name>.npz`` per video with ``points (sum N_t, 3)``
float32 and ``frame_sizes (T,)`` (no pickled objects); the loader also reads the released form
(``data``, an object array of frames in the ``/ 65535`` unit, times 100; needs ``allow_pickle``).

Splits (``protocol``): ``cross-subject`` (NTU 60: the 20 training performers of the NTU RGB+D
paper; NTU 120: its 53), ``cross-view`` (NTU 60: cameras 2 and 3 train, camera 1 tests),
``cross-setup`` (NTU 120: even setups train). ``version: 60`` reads actions 1-60 of setups 1-17.
Clips as the released loaders: ``num_frames`` frames ``step`` apart (2), one clip starting at every
``step``-th frame (``clip_step`` other than ``step`` changes the starts only: 1 reads every window,
as a stream would), each frame resampled to ``num_points`` (a function of seed, video, frame and
epoch, as every loader here).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from ...utils.paths import need_dir
from ..params import known_params
from ..pipeline.sampling import point_rng, resample_indices
from .jobs import Summary, run_jobs
from .video_clips import VideoClips, frame_problems, read_depth_png, read_video, write_video

if TYPE_CHECKING:
    from ..section import DataConfig

W, H, FOCAL = 512, 424, 280.0
DEPTH_UNIT = 100.0 / 65535.0  # matplotlib's 16-bit PNG as value / 65535, then the loader's * 100
NAME = re.compile(r"^S(\d{3})C(\d{3})P(\d{3})R(\d{3})A(\d{3})$")
FRAME = re.compile(r"^MDepth-(\d{8})\.png$")
#: the training performers of cross-subject: NTU RGB+D (Shahroudy et al. 2016) and NTU RGB+D 120 (Liu et al. 2019)
CS_60 = (1, 2, 4, 5, 8, 9, 13, 14, 15, 16, 17, 18, 19, 25, 27, 28, 31, 34, 35, 38)
CS_120 = CS_60 + (45, 46, 47, 49, 50, 52, 53, 54, 55, 56, 57, 58, 59, 70, 74, 78, 80, 81, 82, 83, 84, 85, 86, 89,
                  91, 92, 93, 94, 95, 97, 98, 100, 103)
CV_TRAIN_CAMERAS = (2, 3)
PROTOCOLS = {60: ("cross-subject", "cross-view"), 120: ("cross-subject", "cross-setup")}


def parse_name(name: str) -> tuple[int, int, int, int, int]:
    """(setup, camera, performer, replication, action) of ``SsssCcccPpppRrrrAaaa[.npz]``."""
    m = NAME.match(name[:-4] if name.endswith(".npz") else name)
    if not m:
        raise ValueError(f"{name!r} is not an NTU RGB+D video name (SsssCcccPpppRrrrAaaa)")
    return tuple(int(g) for g in m.groups())  # type: ignore[return-value]


def in_train(name: str, protocol: str, version: int) -> bool:
    """Whether the video ``name`` is in the training split of ``protocol`` (NTU ``version``)."""
    if protocol not in PROTOCOLS.get(version, ()):
        raise ValueError(f"NTU RGB+D {version} has the protocols {PROTOCOLS.get(version, ())}, not {protocol!r}")
    setup, camera, performer, _, _ = parse_name(name)
    if protocol == "cross-subject":
        return performer in (CS_60 if version == 60 else CS_120)
    if protocol == "cross-view":
        return camera in CV_TRAIN_CAMERAS
    return setup % 2 == 0


def read_depth_folder(folder: str | os.PathLike) -> list[np.ndarray]:
    """The frames ``(424, 512)`` uint16 of one video folder (``MDepth-%08d.png``, in number order);
    an 8-bit PNG or another size is refused naming the file."""
    d = Path(folder)
    files = sorted((f for f in d.iterdir() if FRAME.match(f.name)), key=lambda f: int(FRAME.match(f.name).group(1)))
    if not files:
        raise ValueError(f"{d}: no MDepth-%08d.png depth maps")
    out = []
    for f in files:
        a = read_depth_png(f, "NTU RGB+D masked")
        if a.shape != (H, W):
            raise ValueError(f"{f}: {a.shape[1]} x {a.shape[0]}, NTU RGB+D depth maps are {W} x {H}")
        out.append(a.astype(np.uint16))
    return out


def backproject(depth: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` float32 of one depth map ``(424, 512)`` in the released unit (module doc)."""
    v, u = np.nonzero(depth)
    z = depth[v, u].astype(np.float64) * DEPTH_UNIT
    return np.stack([(u - W / 2) / FOCAL * z, (v - H / 2) / FOCAL * z, z], 1).astype(np.float32)


#: the released preprocessing's files: frames under ``data`` in the / 65535 unit, times the loader's 100
RELEASED = ("data", 100.0)


def read_ntu_video(path: str | os.PathLike, allow_pickle: bool = False) -> list[np.ndarray]:
    """Frames of a prepared video: ours, or the released ``data`` object array (times 100)."""
    return read_video(path, allow_pickle, RELEASED)


class NTURGBD(VideoClips):
    """Clips of prepared NTU RGB+D videos in ``root`` (module doc). Items: ``points (num_frames,
    num_points, 3)``, ``label`` (action - 1), ``sequence_id``, ``clip_start``."""

    released = RELEASED

    def __init__(self, root: str | os.PathLike, split: str, num_frames: int, version: int = 60,
                 protocol: str = "cross-subject", step: int = 2, clip_step: int | None = None, num_points: int = 2048,
                 seed: int = 0, allow_pickle: bool = False, val_subjects: tuple[int, ...] = ()):
        if split not in ("train", "val", "test"):
            raise ValueError(f"NTU RGB+D has the splits train, val (val_subjects) and test, not {split!r}")
        val_subjects = tuple(val_subjects or ())
        if split == "val" and not val_subjects:
            raise ValueError("NTU RGB+D has no validation split unless val_subjects holds out training performers")
        if version not in PROTOCOLS:
            raise ValueError(f"version must be 60 or 120, got {version!r}")
        if step < 1 or (clip_step is not None and clip_step < 1):
            raise ValueError(f"step and clip_step must be >= 1, got {step}, {clip_step}")
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"NTU RGB+D folder {self.root} does not exist")
        files = sorted(f for f in self.root.iterdir() if f.suffix == ".npz" and NAME.match(f.stem))
        if version == 60:
            files = [f for f in files if parse_name(f.stem)[4] <= 60 and parse_name(f.stem)[0] <= 17]
        def side(name: str) -> str:  # the split of a video: the held-out training performers validate
            if not in_train(name, protocol, version):
                return "test"
            return "val" if parse_name(name)[2] in val_subjects else "train"

        self.files = [f for f in files if side(f.stem) == split]
        if not self.files:
            raise ValueError(f"{self.root} holds no prepared NTU RGB+D {version} videos of the {protocol} {split} split")
        self.num_frames, self.step, self.num_points, self.seed = num_frames, step, num_points, seed
        self.clip_step, self.allow_pickle = clip_step or step, allow_pickle
        self.labels = [parse_name(f.stem)[4] - 1 for f in self.files]
        span = step * (num_frames - 1)
        self.index_map = [(v, t) for v, f in enumerate(self.files) for t in range(0, self._length(v) - span, self.clip_step)]
        if not self.index_map:
            raise ValueError(f"every video of {self.root} ({split}) is shorter than {num_frames} frames {step} apart")

    def _clip(self, v: int, t: int, epoch: int | None) -> dict[str, torch.Tensor]:
        frames = self._video(v)
        out = []
        for f in range(t, t + self.step * self.num_frames, self.step):
            if len(frames[f]) == 0:
                raise ValueError(f"{self.files[v]}: frame {f} holds no points")
            out.append(frames[f][resample_indices(len(frames[f]), self.num_points, point_rng(self.seed, v, f, epoch))])
        return {"points": torch.from_numpy(np.stack(out)).float(), "label": torch.tensor(self.labels[v]),
                "sequence_id": torch.tensor(v), "clip_start": torch.tensor(t)}

    def describe(self) -> dict:
        return {"root": str(self.root), "files": len(self.files), "num_frames": self.num_frames, "step": self.step,
                "clip_step": self.clip_step, "num_points": self.num_points}


def _ntu_job(src: Path, dst: Path) -> None:
    frames = [backproject(d) for d in read_depth_folder(src)]
    if not any(len(f) for f in frames):
        raise ValueError("every frame is empty (no pixel with depth > 0)")
    write_video(dst, frames)


def prepare_ntu(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                progress: bool | None = None) -> Summary:
    """Every video folder of ``raw`` (``nturgb+d_depth_masked``, or a folder holding it) to
    ``out/<name>.npz``; a video already written is skipped (``run_jobs``)."""
    raw, out = Path(raw), Path(out)
    need_dir(raw, "raw folder")
    if (raw / "nturgb+d_depth_masked").is_dir():
        raw = raw / "nturgb+d_depth_masked"
    jobs, skips = [], []
    for f in sorted(raw.iterdir()):
        if f.is_dir() and NAME.match(f.name):
            jobs.append((f.name, out / f"{f.name}.npz", _ntu_job, (f, out / f"{f.name}.npz")))
        else:
            skips.append((f.name, "not an NTU RGB+D video folder (SsssCcccPpppRrrrAaaa)"))
    if not jobs:
        raise ValueError(f"{raw} holds no NTU RGB+D video folders (SsssCcccPpppRrrrAaaa/MDepth-%08d.png)")
    out.mkdir(parents=True, exist_ok=True)
    s = run_jobs(jobs, workers, progress)
    s.skipped = skips + s.skipped
    return s


def check_ntu(root: str | os.PathLike, allow_pickle: bool = False) -> list[str]:
    """Problems of a prepared NTU RGB+D folder, each naming its file (empty: all good)."""
    root = Path(root)
    if not root.is_dir():
        return [f"{root}: folder does not exist"]
    files = sorted(f for f in root.iterdir() if f.suffix == ".npz" and not f.name.startswith("."))
    if not files:
        return [f"{root}: no prepared videos (SsssCcccPpppRrrrAaaa.npz)"]
    problems = []
    for f in files:
        if not NAME.match(f.stem):
            problems.append(f"{f.name}: not an NTU RGB+D name (SsssCcccPpppRrrrAaaa.npz)")
            continue
        if not 1 <= parse_name(f.stem)[4] <= 120:
            problems.append(f"{f.name}: action {parse_name(f.stem)[4]} outside 1..120")
        try:
            frames = read_ntu_video(f, allow_pickle)
        except ValueError as e:
            problems.append(f"{f.name}: {e}")
            continue
        problems += frame_problems(f.name, frames)
    return problems


def build_ntu(cfg: "DataConfig", split: str, num_frames: int):
    """The ``ntu`` dataset of a ``data`` config section (params: version, protocol, step,
    clip_step, num_points, allow_pickle, val_subjects: training performers held out to validate)."""
    if not cfg.root:
        raise ValueError("ntu needs data.root: a folder made by `meteornet data prepare ntu`")
    params = known_params(cfg, {"version", "protocol", "step", "clip_step", "num_points", "allow_pickle", "val_subjects"})
    return NTURGBD(cfg.root, split, num_frames, seed=cfg.data_seed, **params)
