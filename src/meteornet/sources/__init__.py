"""Sequence sources: the frames of a recording, in order, with their timestamps.

* :class:`FolderSource`: a folder of one file per frame (raw ``.bin`` of a known layout,
  ``.pcd``, ``.ply``, ``.npy``, ``.npz``, ``.txt``), in name order; timestamps from a KITTI
  ``times.txt`` (in the folder or its parent, one line per frame) when there is one.
* :class:`BagSource`: ``sensor_msgs/PointCloud2`` messages of one topic of a ROS 1 bag
  (``.bag``), a ROS 2 bag (its folder, SQLite3 or MCAP storage; bags that store no message
  definitions read with rosbags' typestore of their distribution) or a bare MCAP file
  (``.mcap``, ROS 2 CDR messages).
* :class:`OusterSource` (``[ouster]`` extra): an Ouster OSF file, or a pcap of sensor packets
  with its metadata json, through ``ouster-sdk``.
* :class:`Argoverse2Source`: the LiDAR sweeps of an Argoverse 2 sensor log (``.feather``).

Every frame is a :class:`Frame` (points, intensity, timestamp). One policy for invalid points in
every reader: points with a NaN or infinite coordinate, and returns at exactly the origin (many
drivers publish "no return" there: 18 % of an Ouster OS-1-128 scan), are dropped and counted, and
the count is said once per recording (:meth:`Source.note`, a warning at the end of the first
pass); ``keep_invalid=True`` keeps them. :func:`open_source` picks the reader from the path.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

POINT_SUFFIXES = (".bin", ".pcd", ".ply", ".npy", ".npz", ".txt")


@dataclass
class Frame:
    """One frame: ``points (N, 3)`` float32, ``intensity (N,)`` float32 or None, ``timestamp``
    in seconds (None when the source has none), ``index`` in the source, ``dropped``: invalid
    points left out of it."""

    points: np.ndarray
    timestamp: float | None
    index: int
    intensity: np.ndarray | None = None
    dropped: int = 0


class InvalidPointsWarning(UserWarning):
    """A recording had invalid points (NaN, inf, or at the origin), dropped."""


def invalid_mask(points: np.ndarray) -> np.ndarray:
    """True for the points to drop: a NaN or infinite coordinate, or exactly (0, 0, 0)."""
    return ~np.isfinite(points).all(axis=1) | (points == 0).all(axis=1)


class Source:
    """What every reader shares: the invalid-point policy and its count.

    Subclasses implement ``_frames()`` yielding ``(points, intensity, timestamp)``; iteration
    yields :class:`Frame` objects. ``intensity_range``: the nominal range of the source's
    intensity (e.g. ``(0, 1)`` for KITTI reflectance, ``(0, 255)`` for 8-bit sensors), or None
    when unknown; ``normalize_intensity=True`` divides intensity by its upper end so that every
    source gives 0..1."""

    intensity_range: tuple[float, float] | None = None

    def __init__(self, keep_invalid: bool = False, normalize_intensity: bool = False):
        self.keep_invalid = keep_invalid
        self.normalize_intensity = normalize_intensity
        self.dropped = 0  # invalid points dropped in the pass under way (or the last one)
        self.points_read = 0
        self._said = False

    def _frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None, float | None]]:  # pragma: no cover
        raise NotImplementedError

    def __iter__(self) -> Iterator[Frame]:
        self.dropped = self.points_read = 0  # counted as the frames come (a pass may stop early)
        for i, (pts, inten, t) in enumerate(self._frames()):
            pts = np.asarray(pts, dtype=np.float32)
            n = 0
            self.points_read += len(pts)
            if not self.keep_invalid and len(pts):
                bad = invalid_mask(pts)
                n = int(bad.sum())
                if n:
                    pts = pts[~bad]
                    inten = None if inten is None else inten[~bad]
            if inten is not None:
                inten = np.asarray(inten, dtype=np.float32)
                if self.normalize_intensity:
                    inten = inten / self._intensity_scale(inten)
            self.dropped += n
            yield Frame(np.ascontiguousarray(pts), t, i, None if inten is None else np.ascontiguousarray(inten), n)
        note = self.note()
        if note and not self._said:
            self._said = True
            warnings.warn(note, InvalidPointsWarning, stacklevel=2)

    def _intensity_scale(self, inten: np.ndarray) -> float:
        if self.intensity_range is not None:
            return float(self.intensity_range[1]) or 1.0
        hi = float(inten.max()) if inten.size else 1.0  # unknown range: the smallest usual one that holds it
        return 1.0 if hi <= 1.0 else 255.0 if hi <= 255.0 else 65535.0

    def note(self) -> str | None:
        """A line about the invalid points the pass dropped (None when none were)."""
        if not self.dropped:
            return None
        share = 100.0 * self.dropped / max(self.points_read, 1)
        return (f"{self.describe()}: dropped {self.dropped:,} invalid points of {self.points_read:,} ({share:.1f} %: NaN, "
                "inf or at the origin, a sensor's 'no return'); keep_invalid=True keeps them")

    def describe(self) -> str:
        return str(getattr(self, "path", getattr(self, "folder", type(self).__name__)))


def open_source(path: str | os.PathLike, topic: str | None = None, *, layout: str | None = None,
                metadata: str | os.PathLike | None = None, keep_invalid: bool = False,
                normalize_intensity: bool = False) -> Source:
    """The reader of ``path``: :class:`BagSource` for ``.bag`` / ``.mcap`` files and ROS 2 bag
    folders (with a ``metadata.yaml``), :class:`OusterSource` for ``.osf`` and ``.pcap`` files
    (``metadata``: the pcap's sensor json, default beside it), :class:`Argoverse2Source` for an
    Argoverse 2 log folder (``sensors/lidar/*.feather``), else :class:`FolderSource`
    (``layout``: the columns of its ``.bin`` frames)."""
    from .argoverse import Argoverse2Source
    from .bags import BagSource
    from .folder import FolderSource
    from .ouster import OusterSource

    p = Path(path)
    kw = {"keep_invalid": keep_invalid, "normalize_intensity": normalize_intensity}
    bag = (p.is_file() and p.suffix.lower() in (".bag", ".mcap")) or (p.is_dir() and (p / "metadata.yaml").is_file())
    if topic is not None and not bag:
        raise ValueError(f"topic= applies to bags and MCAP files; {p} is not one")
    if bag:
        return BagSource(p, topic, **kw)
    if layout is not None and not p.is_dir():
        raise ValueError(f"layout= applies to folders of .bin frames; {p} is not one")
    if metadata is not None and p.suffix.lower() != ".pcap":
        raise ValueError(f"metadata= applies to Ouster .pcap files; {p} is not one")
    if p.is_file() and p.suffix.lower() in (".osf", ".pcap"):
        return OusterSource(p, metadata=metadata, **kw)
    if p.is_dir() and Argoverse2Source.is_log(p):
        return Argoverse2Source(p, **kw)
    return FolderSource(p, layout=layout, **kw)


def __getattr__(name: str):  # the readers, imported when used
    if name in ("BagSource", "decode_pointcloud2", "POINTCLOUD2"):
        from . import bags

        return getattr(bags, name)
    if name == "FolderSource":
        from .folder import FolderSource

        return FolderSource
    if name == "OusterSource":
        from .ouster import OusterSource

        return OusterSource
    if name == "Argoverse2Source":
        from .argoverse import Argoverse2Source

        return Argoverse2Source
    raise AttributeError(name)


__all__ = ["Argoverse2Source", "BagSource", "FolderSource", "Frame", "InvalidPointsWarning", "OusterSource",
           "POINT_SUFFIXES", "Source", "decode_pointcloud2", "invalid_mask", "open_source"]
