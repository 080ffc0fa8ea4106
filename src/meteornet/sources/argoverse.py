"""Argoverse 2 sensor logs: the LiDAR sweeps of ``<log>/sensors/lidar/<timestamp_ns>.feather``
(:class:`Argoverse2Source`), read with ``pyarrow``. Points in the ego-vehicle frame (x forward,
y left, z up, metres), intensity 0..255, timestamps from the file names (nanoseconds)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..data.real.argoverse2_flow import read_sweep
from .base import Source

class Argoverse2Source(Source):
    """The LiDAR sweeps of an Argoverse 2 sensor log folder, in time order."""

    intensity_range = (0.0, 255.0)

    def __init__(self, folder: str | os.PathLike, **kw):
        super().__init__(**kw)
        self.folder = Path(folder)
        if not self.is_log(self.folder):
            raise ValueError(f"{self.folder} is not an Argoverse 2 log (no sensors/lidar/<timestamp_ns>.feather)")
        files = [f for f in (self.folder / "sensors" / "lidar").glob("*.feather") if f.stem.isdigit()]
        self.files = sorted(files, key=lambda f: int(f.stem))
        self.times = [int(f.stem) * 1e-9 for f in self.files]

    @staticmethod
    def is_log(folder: Path) -> bool:
        lidar = Path(folder) / "sensors" / "lidar"
        return lidar.is_dir() and any(f.stem.isdigit() for f in lidar.glob("*.feather"))

    def __len__(self) -> int:
        return len(self.files)

    def _frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None, float | None]]:
        for f, t in zip(self.files, self.times):
            pts, inten = read_sweep(f)
            yield pts, inten, t
