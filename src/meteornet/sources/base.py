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
    #: why the frame is bad (it holds no valid point; with ``bad_frames="skip"`` also: it could not be
    #: read); its ``points`` are then empty
    problem: str | None = None


@dataclass
class BadFrame:
    """What a reader's ``_frames()`` yields for a frame it cannot read (the reason, the timestamp if known)."""

    reason: str
    timestamp: float | None = None


class InvalidPointsWarning(UserWarning):
    """A recording had invalid points (NaN, inf, or at the origin), dropped."""


def invalid_mask(points: np.ndarray) -> np.ndarray:
    """True for the points to drop: a NaN or infinite coordinate, or exactly (0, 0, 0)."""
    return ~np.isfinite(points).all(axis=1) | (points == 0).all(axis=1)


#: the readers' options as their messages name them in Python; the command line passes its own (CLI_NAMES)
PYTHON_NAMES = {"topic": "topic=", "layout": "layout=", "metadata": "metadata=", "keep_invalid": "keep_invalid=True",
                "pattern": "pattern="}
CLI_NAMES = {"topic": "--topic", "layout": "--bin-fields", "metadata": "--metadata", "keep_invalid": "--keep-invalid",
             "pattern": "--glob"}


class Source:
    """What every reader shares: the invalid-point policy and its count.

    Subclasses implement ``_frames()`` yielding ``(points, intensity, timestamp)``; iteration
    yields :class:`Frame` objects. ``intensity_range``: the nominal range of the source's
    intensity (e.g. ``(0, 1)`` for KITTI reflectance, ``(0, 255)`` for 8-bit sensors), or None
    when unknown; ``normalize_intensity=True`` divides intensity by its upper end so that every
    source gives 0..1."""

    intensity_range: tuple[float, float] | None = None

    def __init__(self, keep_invalid: bool = False, normalize_intensity: bool = False,
                 names: dict[str, str] | None = None, bad_frames: str = "keep"):
        if bad_frames not in ("keep", "raise", "skip"):
            raise ValueError(f"bad_frames must be 'keep', 'raise' or 'skip', got {bad_frames!r}")
        # a frame that cannot be read: raised (keep, raise) or yielded marked (skip); one that holds no
        # valid point: yielded marked (keep, skip) or raised (raise)
        self.bad_frames = bad_frames
        self.names = {**PYTHON_NAMES, **(names or {})}  # how the messages name the options
        self.keep_invalid = keep_invalid
        self.normalize_intensity = normalize_intensity
        self.dropped = 0  # invalid points dropped in the pass under way (or the last one)
        self.points_read = 0
        self._said = False

    def _frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None, float | None]]:  # pragma: no cover
        raise NotImplementedError

    def __iter__(self) -> Iterator[Frame]:
        self.dropped = self.points_read = 0  # counted as the frames come (a pass may stop early)
        for i, item in enumerate(self._frames()):
            if isinstance(item, BadFrame):
                if self.bad_frames != "skip":
                    raise ValueError(f"{self.describe()}: frame {i}: {item.reason}")
                yield Frame(np.zeros((0, 3), np.float32), item.timestamp, i, None, 0, item.reason)
                continue
            pts, inten, t = item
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
            problem = None
            if not len(pts):
                problem = (f"all {n:,} points are invalid (NaN, inf or at the origin)" if n else "the frame holds no points")
                if self.bad_frames == "raise":
                    raise ValueError(f"{self.describe()}: frame {i}: {problem}")
            yield Frame(np.ascontiguousarray(pts), t, i, None if inten is None else np.ascontiguousarray(inten), n, problem)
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
                f"inf or at the origin, a sensor's 'no return'); {self.names['keep_invalid']} keeps them")

    def describe(self) -> str:
        return str(getattr(self, "path", getattr(self, "folder", type(self).__name__)))
