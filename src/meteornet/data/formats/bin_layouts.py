"""Raw float32 ``.bin`` point files: the layout is known, never guessed.

A ``.bin`` is a bare array of little-endian float32 with no header, so its number of values per
point cannot be read from it. The datasets differ: KITTI (and SemanticKITTI) write x, y, z,
reflectance (4 floats); nuScenes and Lyft write x, y, z, intensity, ring index (5 floats). Read
with the wrong width, a file either fails (a count that is not a multiple) or, worse, reads
without error as the wrong points: nuScenes' 100-point file reads as 125 "KITTI" points whose z
holds intensities up to 234.

So: the layout is an argument (``layout=``, ``--bin-fields``), KITTI by default; a folder
convention names it where that is unambiguous (nuScenes' ``LIDAR_TOP/*.pcd.bin``); and a file
read with the default is checked for values a point of that layout cannot have (a coordinate
column that holds small integers, as a ring column does; a ring column that is not integral; a
negative intensity), refused with the layouts it would fit.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: the known layouts: their columns, in file order
LAYOUTS: dict[str, tuple[str, ...]] = {
    "kitti": ("x", "y", "z", "intensity"),          # KITTI Velodyne, SemanticKITTI: reflectance 0..1
    "nuscenes": ("x", "y", "z", "intensity", "ring"),  # nuScenes LIDAR_TOP, Lyft: intensity 0..255, ring 0..31
    "xyz": ("x", "y", "z"),
}
ALIASES = {"lyft": "nuscenes", "semantickitti": "kitti", "xyzi": "kitti", "xyzir": "nuscenes"}
DEFAULT = "kitti"


#: first bytes of file formats a raw float32 ``.bin`` is not (a renamed file would read as points)
OTHER_FORMATS = ((b"\x93NUMPY", "a NumPy .npy file"), (b"PK\x03\x04", "a zip archive (.npz?)"),
                 (b"# .PCD", "a PCD file"), (b"VERSION ", "a PCD file"), (b"ply\n", "a PLY file"), (b"ply\r\n", "a PLY file"),
                 (b"LASF", "a LAS file"), (b"\x89MCAP", "an MCAP file"), (b"#ROSBAG", "a ROS 1 bag"),
                 (b"\x89PNG", "a PNG image"), (b"\x1f\x8b", "a gzip file"))


def refuse_other_format(p: Path) -> None:
    """ValueError when the raw ``.bin`` ``p`` starts with another format's magic bytes."""
    with open(p, "rb") as f:
        head = f.read(16)
    for magic, what in OTHER_FORMATS:
        if head.startswith(magic):
            raise ValueError(f"{p}: a .bin is raw float32 points, but this file is {what} (its first bytes are "
                             f"{magic!r}); give it its own suffix")


def layout_name(layout: str | None) -> str | None:
    """A layout's canonical name (aliases: lyft, semantickitti, xyzi, xyzir); None stays None."""
    if layout is None:
        return None
    name = ALIASES.get(str(layout).lower(), str(layout).lower())
    if name not in LAYOUTS:
        raise ValueError(f"unknown .bin layout {layout!r}: use one of {', '.join(LAYOUTS)} "
                         f"(or {', '.join(ALIASES)})")
    return name


def convention(path: str | os.PathLike) -> str | None:
    """The layout a dataset's folder convention names, where it is unambiguous: nuScenes
    ``.../LIDAR_TOP/<name>.pcd.bin`` (samples and sweeps)."""
    p = Path(path)
    if p.name.lower().endswith(".pcd.bin") and "LIDAR_TOP" in p.parts:
        return "nuscenes"
    return None


def _small_integers(col: np.ndarray) -> float:
    """Share of the non-zero values of ``col`` that are integers in 1..255 (zeros left out:
    many drivers publish no-return points at the origin)."""
    nz = col[col != 0]
    if nz.size == 0:
        return 0.0
    return float(np.mean((nz == np.round(nz)) & (nz >= 1) & (nz <= 255)))


def implausible(arr: np.ndarray, layout: str) -> str | None:
    """Why ``arr (N, width)`` cannot be points of ``layout`` (None when it can)."""
    cols = LAYOUTS[layout]
    arr = arr[np.isfinite(arr).any(axis=1)]  # a row of NaN only is an invalid point in any layout (a sensor's gap)
    if not np.isfinite(arr[:, :3]).all() and np.isnan(arr[:, :3]).mean() > 0.5:
        return "most coordinates are NaN"
    for j, name in enumerate(cols):
        c = arr[:, j]
        c = c[np.isfinite(c)]
        if name in "xyz":
            share = _small_integers(c)
            if share > 0.1 and c.size >= 10:
                return f"{name} holds integers 1..255 in {100 * share:.0f} % of its points (a ring or intensity column read as a coordinate)"
        elif name == "ring":
            if c.size and (np.any(c != np.round(c)) or c.min() < 0 or c.max() > 255):
                return "ring is not an integer in 0..255"
        elif name == "intensity":
            if c.size and c.min() < 0:
                return f"intensity is negative (down to {c.min():.3g})"
    return None


def _layouts_that_fit(raw: np.ndarray, but: str) -> list[str]:
    """The layouts other than ``but`` whose width divides the file and whose values are plausible."""
    return [k for k, cols in LAYOUTS.items()
            if k != but and raw.size % len(cols) == 0 and implausible(raw.reshape(-1, len(cols)), k) is None]


def read_bin(path: str | os.PathLike, layout: str | None = None) -> tuple[np.ndarray, dict[str, np.ndarray], str]:
    """``(xyz (N, 3) float32, {column: (N,) float32} of the rest, layout used)`` of a raw
    ``.bin``. ``layout`` None: the folder convention's, else KITTI's, checked for plausibility
    (a file that fits only other layouts is refused, naming them); a given layout is trusted
    (only its width is checked)."""
    p = Path(path)
    refuse_other_format(p)
    raw = np.fromfile(p, dtype="<f4")
    given = layout_name(layout)
    name = given or convention(p) or DEFAULT
    width = len(LAYOUTS[name])
    if raw.size % width:
        others = _layouts_that_fit(raw, but=name)
        hint = f"; it fits {', '.join(f'{k} ({len(LAYOUTS[k])} floats)' for k in others)}" if others else ""
        raise ValueError(f"{p}: a {name} .bin holds float32 x{width} per point ({', '.join(LAYOUTS[name])}); "
                         f"{raw.size} floats is not a multiple of {width} (truncated?){hint}: pass layout= (--bin-fields)")
    arr = raw.reshape(-1, width)
    if given is None and raw.size:
        why = implausible(arr, name)
        if why is not None:
            others = _layouts_that_fit(raw, but=name)
            hint = (f"; it reads as {' or '.join(others)} ({'; '.join(', '.join(LAYOUTS[k]) for k in others)})"
                    if others else "")
            raise ValueError(f"{p}: read as {name} ({', '.join(LAYOUTS[name])}: float32 x{width}) its values are not "
                             f"points: {why}{hint}. Pass the layout: layout= / --bin-fields "
                             f"{others[0] if others else '...'}")
    xyz = np.ascontiguousarray(arr[:, :3])
    return xyz, {c: np.ascontiguousarray(arr[:, j]) for j, c in enumerate(LAYOUTS[name]) if j >= 3}, name
