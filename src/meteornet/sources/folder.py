"""A folder of one point file per frame, in name order (:class:`FolderSource`)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .base import POINT_SUFFIXES, Source

#: files of a KITTI-style sequence folder that are not frames
NOT_FRAMES = ("times.txt", "calib.txt", "poses.txt")


def read_frame(f: Path, layout: str | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(points (N, 3), intensity (N,) or None)`` of one frame file, invalid points included.
    An organised cloud ``(H, W, C >= 3)`` (a range image's points, an organised depth camera
    cloud) is flattened row by row; its first three channels are x, y, z and a fourth, if any,
    the intensity."""
    from ..data.formats.point_files import naming_file, read_pcd, read_ply

    ext = f.suffix.lower()
    with naming_file(f):
        if ext == ".bin":
            from ..data.formats.bin_layouts import read_bin

            xyz, extra, _ = read_bin(f, layout)
            return xyz, extra.get("intensity")
        if ext == ".pcd":
            return read_pcd(f, intensity=True)
        if ext == ".ply":
            return read_ply(f, intensity=True)
        inten = None
        if ext == ".npy":
            arr = np.load(f, allow_pickle=False)
        elif ext == ".npz":
            from ..data.formats.point_files import NPZ_KEYS, _npz_first

            with np.load(f, allow_pickle=False) as z:
                _, arr = _npz_first(z, NPZ_KEYS, f)
                if "intensity" in z.files:
                    inten = np.asarray(z["intensity"]).reshape(-1)
        else:
            arr = np.loadtxt(f, ndmin=2)
    arr = np.asarray(arr)
    shape = arr.shape
    if arr.ndim == 3 and arr.shape[-1] >= 3:  # organised: (H, W, C)
        arr = arr.reshape(-1, arr.shape[-1])
    if arr.ndim != 2 or arr.shape[1] < 3 or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{f}: one frame of points (N, 3+) or an organised cloud (H, W, 3+) expected, got shape {shape} "
                         f"dtype {arr.dtype}")
    if inten is None and arr.shape[1] >= 4:
        inten = arr[:, 3]
    if inten is not None and len(inten) != len(arr):
        raise ValueError(f"{f}: intensity has {len(inten)} values for {len(arr)} points")
    return arr[:, :3], inten


class FolderSource(Source):
    """The point files of ``folder`` (suffixes :data:`POINT_SUFFIXES`, one kind per folder;
    ``times.txt``, ``calib.txt`` and ``poses.txt`` are not frames) in name order. ``layout``:
    the columns of raw ``.bin`` frames (:mod:`meteornet.data.formats.bin_layouts`; default KITTI's, or
    the folder convention's, each file checked)."""

    def __init__(self, folder: str | os.PathLike, layout: str | None = None, **kw):
        super().__init__(**kw)
        from ..data.formats.bin_layouts import layout_name

        self.folder = Path(folder)
        if self.folder.is_file():
            raise ValueError(f"{self.folder} is a file; a sequence is a folder of point files (one per frame), a bag, "
                             "an MCAP, OSF or pcap file")
        if not self.folder.is_dir():
            raise FileNotFoundError(f"{self.folder} does not exist")
        self.layout = layout_name(layout)
        files = sorted(p for p in self.folder.iterdir() if p.is_file() and p.suffix.lower() in POINT_SUFFIXES
                       and p.name.lower() not in NOT_FRAMES)
        kinds = sorted({p.suffix.lower() for p in files})
        if not files:
            raise ValueError(f"{self.folder} holds no point files ({' '.join(POINT_SUFFIXES)})")
        if len(kinds) > 1:
            raise ValueError(f"{self.folder} mixes point files of kinds {', '.join(kinds)}: keep one kind per sequence")
        self.files = files
        self.times = self._times()
        self.intensity_range = None
        if kinds == [".bin"]:
            from ..data.formats.bin_layouts import convention

            name = self.layout or convention(files[0]) or "kitti"
            self.intensity_range = (0.0, 255.0) if name == "nuscenes" else None  # KITTI-layout files vary: inferred

    def _times(self) -> list[float] | None:
        for f in (self.folder / "times.txt", self.folder.parent / "times.txt"):
            if f.is_file():
                t = np.loadtxt(f, ndmin=1)
                if len(t) != len(self.files):
                    raise ValueError(f"{f} has {len(t)} timestamps for the {len(self.files)} frames of {self.folder}")
                return [float(x) for x in t]
        return None

    def __len__(self) -> int:
        return len(self.files)

    def _frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None, float | None]]:
        for i, f in enumerate(self.files):
            pts, inten = read_frame(f, self.layout)
            yield pts, inten, None if self.times is None else self.times[i]
