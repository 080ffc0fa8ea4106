"""A folder of one point file per frame, in name order (:class:`FolderSource`)."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .base import POINT_SUFFIXES, BadFrame, Source

#: files of a KITTI-style sequence folder that are not frames
NOT_FRAMES = ("times.txt", "calib.txt", "poses.txt")


def read_frame(f: Path, layout: str | None = None) -> tuple[np.ndarray, np.ndarray | None, float | None]:
    """``(points (N, 3), intensity (N,) or None, time or None)`` of one frame file, invalid points
    included; the time is a PCD's from its per-point time field (:func:`read_pcd`), else None.
    An organised cloud ``(H, W, C >= 3)`` (a range image's points, an organised depth camera
    cloud) is flattened row by row; its first three channels are x, y, z and a fourth, if any,
    the intensity."""
    from ..data.formats.point_files import naming_file, read_pcd, read_ply

    ext = f.suffix.lower()
    with naming_file(f):
        if ext == ".bin":
            from ..data.formats.bin_layouts import read_bin

            xyz, extra, _ = read_bin(f, layout)
            return xyz, extra.get("intensity"), None
        if ext == ".pcd":
            return read_pcd(f, intensity=True, time=True)
        if ext == ".ply":
            return (*read_ply(f, intensity=True), None)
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
    return arr[:, :3], inten, None


#: digits of an integer file name that is a timestamp: its unit in seconds and the unit's name (Lyft,
#: RoboSense, ROS exports)
STAMP_DIGITS = {19: (1e-9, "ns"), 16: (1e-6, "us"), 13: (1e-3, "ms"), 10: (1.0, "s")}


def _name_pattern(p: Path) -> str:
    """A file's name with its digits as ``*``: ``points_0007.npy`` -> ``points_*.npy``."""
    return re.sub(r"[0-9]+", "*", p.name)


class FolderSource(Source):
    """The point files of ``folder`` (suffixes :data:`POINT_SUFFIXES`, one kind per folder;
    ``times.txt``, ``calib.txt`` and ``poses.txt`` are not frames) in name order; ``pattern``: a
    glob that picks the frames (e.g. ``points_*.npy`` of an Open3D-ML folder that also holds
    ``labels_*.npy``: two name patterns of several files each are refused without one). ``layout``: the columns of raw ``.bin`` frames
    (:mod:`meteornet.data.formats.bin_layouts`; default KITTI's, or the folder convention's, each
    file checked). Timestamps (``time_source`` says which): ``times.txt`` beside the frames or in
    the folder above, one per frame, or indexed by the frames' numbers where frames are missing
    (``000000.bin`` ...); else the file names where they are timestamps (19 digits: nanoseconds,
    16: microseconds, 13: milliseconds, 10: seconds, or seconds with a fraction); else a PCD's
    per-point ``time_stamp`` field (RoboSense; its median); else none."""

    def __init__(self, folder: str | os.PathLike, layout: str | None = None, pattern: str | None = None, **kw):
        super().__init__(**kw)
        from ..data.formats.bin_layouts import layout_name

        self.folder = Path(folder)
        if self.folder.is_file():
            raise ValueError(f"{self.folder} is a file; a sequence is a folder of point files (one per frame), a bag, "
                             "an MCAP, OSF or pcap file")
        if not self.folder.is_dir():
            raise FileNotFoundError(f"{self.folder} does not exist")
        self.layout = layout_name(layout)
        found = self.folder.glob(pattern) if pattern else self.folder.iterdir()
        files = sorted(p for p in found if p.is_file() and p.suffix.lower() in POINT_SUFFIXES
                       and p.name.lower() not in NOT_FRAMES)
        kinds = sorted({p.suffix.lower() for p in files})
        if not files:
            raise ValueError(f"{self.folder} holds no point files ({' '.join(POINT_SUFFIXES)})"
                             + (f" matching {self.names['pattern']} {pattern!r}" if pattern else ""))
        if len(kinds) > 1:
            raise ValueError(f"{self.folder} mixes point files of kinds {', '.join(kinds)}: keep one kind per sequence, "
                             f"or pick the frames with {self.names['pattern']} PATTERN")
        groups: dict[str, int] = {}
        for f in files:
            groups[_name_pattern(f)] = groups.get(_name_pattern(f), 0) + 1
        if sum(n > 1 for n in groups.values()) > 1 and not pattern:  # e.g. points_*.npy beside labels_*.npy
            said = ", ".join(f"{g}: {n}" for g, n in sorted(groups.items(), key=lambda kv: -kv[1]))
            raise ValueError(f"{self.folder} holds point files of {len(groups)} name patterns ({said}): pick the frames "
                             f"with {self.names['pattern']} '{max(groups, key=lambda g: (groups[g], 'point' in g))}'")
        if self.layout is not None and kinds != [".bin"]:
            raise ValueError(f"{self.names['layout']} applies to .bin frames; {self.folder} holds {kinds[0]} files")
        self.files = files
        self.times, self.time_source = self._times()
        self.intensity_range = None
        if kinds == [".bin"]:
            from ..data.formats.bin_layouts import convention

            name = self.layout or convention(files[0]) or "kitti"
            self.intensity_range = (0.0, 255.0) if name == "nuscenes" else None  # KITTI-layout files vary: inferred

    def _times(self) -> tuple[list[float] | None, str | None]:
        stems = [f.stem for f in self.files]
        numbers = [int(x) for x in stems] if all(x.isdigit() for x in stems) else None
        for f in (self.folder / "times.txt", self.folder.parent / "times.txt"):
            if f.is_file():
                t = np.loadtxt(f, ndmin=1)
                if len(t) == len(self.files):
                    return [float(x) for x in t], str(f)
                if numbers is not None and max(numbers) < len(t):  # frames missing: a frame's number is its line
                    return [float(t[k]) for k in numbers], f"{f} (line = frame number)"
                hint = (f"; its frame numbers reach {max(numbers)}" if numbers is not None else
                        "; the file names are not frame numbers, so the lines cannot be matched")
                raise ValueError(f"{f} has {len(t)} timestamps for the {len(self.files)} frames of {self.folder}{hint}: "
                                 "give one line per frame")
        epoch = 1e8  # seconds: 1973; a frame number (KITTI raw's 0000000000.bin) is no timestamp
        if numbers is not None and len({len(x) for x in stems}) == 1 and len(stems[0]) in STAMP_DIGITS:
            unit, name = STAMP_DIGITS[len(stems[0])]
            if min(numbers) * unit > epoch:
                return [k * unit for k in numbers], f"file names ({name})"
        if all(re.fullmatch(r"[0-9]{9,10}\.[0-9]+", x) for x in stems) and min(float(x) for x in stems) > epoch:
            return [float(x) for x in stems], "file names (s)"
        return None, None

    def __len__(self) -> int:
        return len(self.files)

    def _frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None, float | None]]:
        for i, f in enumerate(self.files):
            t = None if self.times is None else self.times[i]
            try:
                pts, inten, own = read_frame(f, self.layout)
            except ValueError as e:  # one unreadable file: the reader's policy (bad_frames) says stop or skip
                yield BadFrame(str(e), t)
                continue
            if t is None and own is not None:  # RoboSense: a PCD's per-point time_stamp field
                t, self.time_source = own, "the PCDs' per-point time field (median)"
            yield pts, inten, t
