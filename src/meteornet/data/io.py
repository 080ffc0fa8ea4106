"""Reading single point files a user brings (``meteornet predict``).

``read_points(path)`` returns float32 xyz: ``(N, 3)`` for a frame, or ``(T, N, 3)`` when
an ``.npy`` / ``.npz`` holds a whole sequence. Formats: ``.npy`` (``(N, >=3)`` or ``(T, N,
>=3)``, the first three columns are xyz), ``.npz`` (key ``points``, else ``pc``, ``pos1``
or ``points1``), KITTI Velodyne ``.bin`` (float32 x, y, z, reflectance), and whitespace
or comma separated ``.txt`` / ``.xyz`` / ``.csv``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

NPZ_KEYS = ("points", "pc", "pos1", "points1")


def read_points(path: str | os.PathLike) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"point file {p} does not exist")
    ext = p.suffix.lower()
    try:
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
        else:
            raise ValueError(f"{p}: unsupported point file type {ext!r} (supported: .npy .npz .bin .txt .xyz .csv)")
    except ValueError:
        raise
    except Exception as e:  # noqa: BLE001 - numpy raises many kinds on damaged files
        raise ValueError(f"{p} is unreadable ({type(e).__name__}: {e})") from None
    arr = np.asarray(arr)
    if arr.ndim not in (2, 3) or arr.shape[-1] < 3:
        raise ValueError(f"{p}: expected points (N, 3+) or a sequence (T, N, 3+), got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{p}: points must be numbers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr[..., :3], dtype=np.float32)
