"""Reading single point files a user brings (``meteornet predict``).

``read_points(path)`` returns float32 xyz: ``(N, 3)`` for a frame, or ``(T, N, 3)`` when
an ``.npy`` / ``.npz`` holds a whole sequence. Formats: ``.npy`` (``(N, >=3)`` or ``(T, N,
>=3)``, the first three columns are xyz), ``.npz`` (key ``points``, else ``pc``, ``pos1``
or ``points1``), KITTI Velodyne ``.bin`` (float32 x, y, z, reflectance), whitespace or
comma separated ``.txt`` / ``.xyz`` / ``.csv``, and with the ``[io]`` extra ``.ply``
(plyfile), ``.pcd`` (pypcd4) and ``.las`` (laspy, scaled coordinates).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

NPZ_KEYS = ("points", "pc", "pos1", "points1")


def _optional(name: str):
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError:
        raise ImportError(f"reading this file type needs {name}: pip install 'meteornet[io]'") from None


@contextlib.contextmanager
def naming_file(path: str | os.PathLike):
    """Make every error raised while reading ``path`` name it: a ``ValueError`` that does
    not mention the file yet, and any other library error (numpy, zipfile, ... raise many
    kinds on a damaged file), becomes ``ValueError("<path> is unreadable (...)")``; an
    ``ImportError`` (a missing optional reader) passes unchanged."""
    try:
        yield
    except ImportError:
        raise
    except ValueError as e:
        if str(path) in str(e):
            raise
        raise ValueError(f"{path} is unreadable ({e})") from None
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"{path} is unreadable ({type(e).__name__}: {e})") from None


def read_points(path: str | os.PathLike) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"point file {p} does not exist")
    ext = p.suffix.lower()
    with naming_file(p):
        if ext == ".npy":
            arr = np.load(p, allow_pickle=False)
        elif ext == ".npz":
            with np.load(p, allow_pickle=False) as z:
                key = next((k for k in NPZ_KEYS if k in z.files), None)
                if key is None:
                    raise ValueError(f"{p} has none of the keys {', '.join(NPZ_KEYS)} (it has {', '.join(z.files)})")
                arr = z[key]
        elif ext == ".bin":
            raw = np.fromfile(p, dtype="<f4")
            if raw.size % 4:
                raise ValueError(f"{p}: a KITTI .bin holds float32 x4 per point; {raw.size} floats is not a multiple of 4")
            arr = raw.reshape(-1, 4)
        elif ext in (".txt", ".xyz", ".csv"):
            arr = np.loadtxt(p, delimiter="," if ext == ".csv" else None, ndmin=2)
        elif ext == ".ply":
            plyfile = _optional("plyfile")
            v = plyfile.PlyData.read(str(p))["vertex"]
            arr = np.stack([np.asarray(v[k], dtype=np.float64) for k in ("x", "y", "z")], 1)
        elif ext == ".pcd":
            pypcd4 = _optional("pypcd4")
            arr = pypcd4.PointCloud.from_path(p).numpy(("x", "y", "z"))
        elif ext == ".las":
            laspy = _optional("laspy")
            las = laspy.read(str(p))
            arr = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], 1)
        else:
            raise ValueError(f"{p}: unsupported point file type {ext!r} (supported: .npy .npz .bin .txt .xyz .csv .ply .pcd .las)")
    arr = np.asarray(arr)
    if arr.ndim not in (2, 3) or arr.shape[-1] < 3:
        raise ValueError(f"{p}: expected points (N, 3+) or a sequence (T, N, 3+), got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{p}: points must be numbers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr[..., :3], dtype=np.float32)
