"""Prepared depth videos as point clouds (one ``.npz`` per video: ``points (sum N_t, 3)`` float32 and
``frame_sizes (T,)``, no pickled objects; MSRAction3D's and NTU RGB+D's ``prepare`` write them) and
:class:`VideoClips`, the clips of a folder of them."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from ..formats.point_files import naming_file


def read_depth_png(path: Path, dataset: str) -> np.ndarray:
    """One 16-bit PNG depth map ``(H, W)`` uint16 (millimetres); an 8-bit PNG, a picture of the depth
    and not the depth, is refused naming the file and ``dataset``."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with the [show] extra
        raise ImportError("reading PNG depth maps needs Pillow: pip install pillow") from None
    with naming_file(path), Image.open(path) as im:
        if im.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise ValueError(f"{path}: a {im.mode} PNG; {dataset} depth maps are 16-bit millimetres (mode I;16): "
                             "this one is a picture of the depth, not the depth")
        return np.asarray(im).astype(np.uint16)


def write_video(path: Path, frames: list[np.ndarray]) -> None:
    from ...utils.atomic import atomic_savez

    sizes = np.array([len(f) for f in frames], dtype=np.int64)
    pts = np.concatenate(frames).astype(np.float32) if frames else np.zeros((0, 3), np.float32)
    atomic_savez(path, points=pts, frame_sizes=sizes)


def read_video(path: str | os.PathLike, allow_pickle: bool = False,
               released: tuple[str, float] = ("point_clouds", 1.0)) -> list[np.ndarray]:
    """Frames ``[(N_t, 3)]`` of a prepared video: ours (``points`` + ``frame_sizes``) or the
    released code's (an object array of frames under ``released[0]``, times ``released[1]``:
    MSRAction3D's ``point_clouds``, NTU RGB+D's ``data`` in its / 65535 unit; needs
    ``allow_pickle=True``)."""
    p = Path(path)
    key, scale = released
    with naming_file(p):
        try:
            with np.load(p, allow_pickle=allow_pickle) as z:
                if "points" in z.files and "frame_sizes" in z.files:
                    pts, sizes = z["points"], z["frame_sizes"]
                    if pts.ndim != 2 or pts.shape[1] != 3 or sizes.ndim != 1 or int(sizes.sum()) != len(pts) or (sizes < 0).any():
                        raise ValueError(f"{p}: points {pts.shape} do not match frame_sizes (sum {int(sizes.sum())})")
                    return np.split(pts.astype(np.float32), np.cumsum(sizes)[:-1])
                if key in z.files:
                    return [np.asarray(f, dtype=np.float32).reshape(-1, 3) * scale for f in z[key]]
                raise ValueError(f"{p} has neither points/frame_sizes nor {key} (keys: {', '.join(z.files)})")
        except ValueError as e:
            if "allow_pickle" in str(e):
                raise ValueError(f"{p} holds pickled frames (the original code's format): pass allow_pickle=True if you trust it") from None
            raise


def frame_problems(name: str, frames: list[np.ndarray]) -> list[str]:
    """What ``data check`` reports of a prepared video's frames, each line naming ``name``: no
    frames, empty frames, NaN / inf coordinates, points with depth <= 0 (empty: all good)."""
    if not frames:
        return [f"{name}: no frames"]
    problems = []
    empty = [t for t, fr in enumerate(frames) if len(fr) == 0]
    if empty:
        problems.append(f"{name}: empty frame(s) {empty[:5]}")
    if not all(np.isfinite(fr).all() for fr in frames):
        problems.append(f"{name}: NaN or inf coordinates")
    elif any(len(fr) and (fr[:, 2] <= 0).any() for fr in frames):
        problems.append(f"{name}: points with depth <= 0")
    return problems


class VideoClips(torch.utils.data.Dataset):
    """Clips of prepared videos (one ``.npz`` per video, :func:`write_video`): the videos read on
    first use and kept, ``index_map`` the ``(video, start)`` of every clip; a subclass sets
    ``files``, ``index_map``, ``allow_pickle`` (and ``released``) and gives ``_clip(v, t, epoch)``."""

    files: list[Path]
    index_map: list[tuple[int, int]]
    allow_pickle: bool = False
    released: tuple[str, float] = ("point_clouds", 1.0)  # the released files' key and scale (read_video)

    def _read(self, path: Path) -> list[np.ndarray]:
        return read_video(path, self.allow_pickle, self.released)

    def _length(self, v: int) -> int:
        with np.load(self.files[v], allow_pickle=self.allow_pickle) as z:
            if "frame_sizes" in z.files:
                return len(z["frame_sizes"])
        return len(self._video(v))

    def _video(self, v: int) -> list[np.ndarray]:
        videos = self.__dict__.setdefault("_videos", {})
        if v not in videos:
            videos[v] = self._read(self.files[v])
        return videos[v]

    def __len__(self) -> int:
        return len(self.index_map)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        return self.get_epoch(k, None)

    def get_epoch(self, k: int, epoch: int | None) -> dict[str, torch.Tensor]:
        """Clip ``k`` with the point subsets of ``epoch`` (None: the fixed ones)."""
        if not 0 <= k < len(self.index_map):
            raise IndexError(f"clip {k} out of range for {len(self.index_map)} clips")
        return self._clip(*self.index_map[k], epoch)

    def _clip(self, v: int, t: int, epoch: int | None) -> dict[str, torch.Tensor]:
        raise NotImplementedError
