"""What every reader of :mod:`meteornet.sources` shares: :class:`Frame`, :class:`Source` (the
invalid-point policy and its count, intensity normalisation) and :func:`invalid_mask`."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass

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
