"""Reading single point files a user brings (``meteornet predict``).

``read_points(path)`` returns float32 xyz ``(N, 3)`` of one frame. A 3-D array ``(A, B, C)`` in
an ``.npy`` / ``.npz`` is, in every verb, one organised frame ``(H, W, C)`` (a range image's
points, e.g. SqueezeSeg's ``(64, 512, 6)``: x, y, z, intensity, range, label; an organised depth
camera cloud), its rows flattened in order; ``sequence=True`` (``meteornet predict --sequence``)
reads it as a whole sequence ``(T, N, C)`` instead and returns ``(T, N, 3)``. Formats: ``.npy``
(``(N, >=3)`` or 3-D as above, the first three columns are xyz), ``.npz`` (key ``points``, else ``pc``, ``pos1``
or ``points1``), raw float32 ``.bin`` (KITTI's x, y, z, reflectance by default; nuScenes /
Lyft's x, y, z, intensity, ring with ``layout="nuscenes"``: :mod:`meteornet.data.formats.bin_layouts`), whitespace or
comma separated ``.txt`` / ``.xyz`` / ``.csv``, and with the ``[io]`` extra ``.ply``
(plyfile), ``.pcd`` (pypcd4) and ``.las`` (laspy, scaled coordinates).

``read_points(path, channels=C)`` also returns ``C`` per-point feature channels after xyz,
``(N, 3 + C)``: the columns after xyz of an array format (``.npy``, ``.bin``, ``.txt`` ...),
or an ``.npz``'s ``features`` (else ``rgb``) array. ``.ply`` / ``.pcd`` / ``.las`` give xyz
only (their attributes have no fixed order or scale).

``read_vectors(path, key_names)`` reads a per-point ``(N, 3)`` array (e.g. a frame's
backward scene flow) from ``.npy`` or from an ``.npz`` key.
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


def _npz_first(z, keys: tuple[str, ...], p: Path) -> tuple[str, np.ndarray]:
    """The first of ``keys`` that the open ``.npz`` ``z`` holds, and its array."""
    key = next((k for k in keys if k in z.files), None)
    if key is None:
        raise ValueError(f"{p} has none of the keys {', '.join(keys)} (it has {', '.join(z.files)})")
    return key, z[key]


#: per-point time fields of PCDs that hold absolute times in seconds (RoboSense's time_stamp)
PCD_TIME_FIELDS = ("time_stamp", "timestamp")


def read_pcd(p: Path, intensity: bool = False, time: bool = False) -> tuple:
    """xyz ``(N, 3)`` of a PCD file (its header's point count checked against its data) and, with
    ``intensity``, its ``intensity`` / ``reflectivity`` / ``i`` field (None when it has none); with
    ``time`` also the frame's time from its per-point time field (:data:`PCD_TIME_FIELDS`): the
    median of its finite values when they are absolute times in seconds (after 1973; a field of
    offsets within the scan, as some drivers write, is no frame time), else None."""
    pc = _optional("pypcd4").PointCloud.from_path(p)
    xyz = pc.numpy(("x", "y", "z"))
    if len(xyz) != pc.metadata.points:
        raise ValueError(f"{p}: its header says {pc.metadata.points} points, its data holds {len(xyz)} (truncated?)")
    key = next((k for k in ("intensity", "reflectivity", "i") if k in pc.fields), None) if intensity else None
    out = (xyz, None if key is None else pc.numpy((key,))[:, 0])
    if not time:
        return out
    tkey = next((k for k in PCD_TIME_FIELDS if k in pc.fields), None)
    t = pc.numpy((tkey,))[:, 0].astype(np.float64) if tkey is not None else np.zeros(0)
    t = t[np.isfinite(t)]
    return (*out, float(np.median(t)) if t.size and np.median(t) > 1e8 else None)


def read_ply(p: Path, intensity: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """xyz ``(N, 3)`` of a PLY file's vertices and, with ``intensity``, their ``intensity`` /
    ``reflectance`` / ``scalar_intensity`` property (None when they have none)."""
    v = _optional("plyfile").PlyData.read(str(p))["vertex"]
    xyz = np.stack([np.asarray(v[k], dtype=np.float64) for k in ("x", "y", "z")], 1)
    props = [q.name for q in v.properties]
    key = next((k for k in ("intensity", "reflectance", "scalar_intensity") if k in props), None) if intensity else None
    return xyz, None if key is None else np.asarray(v[key], dtype=np.float32)


def read_points(path: str | os.PathLike, channels: int = 0, layout: str | None = None, sequence: bool = False) -> np.ndarray:
    """See the module doc; ``layout``: the columns of a raw ``.bin``
    (:mod:`meteornet.data.formats.bin_layouts`: kitti, the default, nuscenes, xyz); ``sequence``: a
    3-D array is ``(T, N, C)``, T frames (default: one organised frame ``(H, W, C)``)."""
    p = Path(path)
    if channels < 0:
        raise ValueError(f"channels must be >= 0, got {channels}")
    feats = None
    from ...utils.paths import need_file

    need_file(p, "point file")
    ext = p.suffix.lower()
    if channels and ext in (".ply", ".pcd", ".las"):
        raise ValueError(f"{p}: the model takes {channels} feature channel(s) per point, and {ext} files are read as xyz "
                         "only; give the frames as .npy / .txt (N, 3 + C) or .npz with points and features")
    with naming_file(p):
        if ext == ".npy":
            arr = np.load(p, allow_pickle=False)
        elif ext == ".npz":
            with np.load(p, allow_pickle=False) as z:
                key, arr = _npz_first(z, NPZ_KEYS, p)
                fkey = next((k for k in ("features", "rgb") if k in z.files), None)
                if channels and fkey is not None:
                    feats = np.asarray(z[fkey])
                    if feats.shape[:-1] != arr.shape[:-1] or feats.ndim != arr.ndim:
                        raise ValueError(f"{p}: {fkey} {feats.shape} does not match {key} {arr.shape} point for point")
        elif ext == ".bin":
            from .bin_layouts import read_bin

            xyz, extra, _ = read_bin(p, layout)
            arr = np.concatenate([xyz, *(c[:, None] for c in extra.values())], 1)
        elif ext in (".txt", ".xyz", ".csv"):
            arr = np.loadtxt(p, delimiter="," if ext == ".csv" else None, ndmin=2)
        elif ext == ".ply":
            arr, _ = read_ply(p)
        elif ext == ".pcd":
            arr, _ = read_pcd(p)
        elif ext == ".las":
            laspy = _optional("laspy")
            las = laspy.read(str(p))
            arr = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], 1)
        else:
            raise ValueError(f"{p}: unsupported point file type {ext!r} (supported: .npy .npz .bin .txt .xyz .csv .ply .pcd .las)")
    arr = np.asarray(arr)
    if arr.ndim not in (2, 3) or arr.shape[-1] < 3:
        raise ValueError(f"{p}: expected points (N, 3+), an organised frame (H, W, 3+) or with sequence a sequence "
                         f"(T, N, 3+), got shape {arr.shape}")
    if arr.ndim == 3 and not sequence:  # one organised frame: rows in order
        if feats is not None:
            feats = feats.reshape(-1, feats.shape[-1])
        arr = arr.reshape(-1, arr.shape[-1])
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{p}: points must be numbers, got dtype {arr.dtype}")
    if not channels:
        return np.ascontiguousarray(arr[..., :3], dtype=np.float32)
    if feats is None:
        if arr.shape[-1] < 3 + channels:
            raise ValueError(f"{p}: the model takes {channels} feature channel(s) per point after xyz; the file has "
                             f"{arr.shape[-1] - 3} column(s) after xyz (shape {arr.shape})")
        feats = arr[..., 3:3 + channels]
    elif feats.shape[-1] != channels:
        raise ValueError(f"{p}: the model takes {channels} feature channel(s) per point; its features have "
                         f"{feats.shape[-1]} (shape {feats.shape})")
    if not np.issubdtype(feats.dtype, np.number):
        raise ValueError(f"{p}: features must be numbers, got dtype {feats.dtype}")
    return np.ascontiguousarray(np.concatenate([arr[..., :3], feats], -1), dtype=np.float32)


def read_vectors(path: str | os.PathLike, keys: tuple[str, ...] = ("backward_flow", "flow")) -> np.ndarray:
    """A per-point ``(N, 3)`` float32 array from ``.npy``, or from the first of ``keys`` in an ``.npz``."""
    from ...utils.paths import need_file

    p = need_file(path, "file")
    ext = p.suffix.lower()
    with naming_file(p):
        if ext == ".npy":
            arr = np.load(p, allow_pickle=False)
        elif ext == ".npz":
            with np.load(p, allow_pickle=False) as z:
                _, arr = _npz_first(z, keys, p)
        else:
            raise ValueError(f"{p}: expected .npy or .npz, got {ext!r}")
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{p}: expected (N, 3) numbers, got shape {arr.shape} dtype {arr.dtype}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{p}: contains NaN or inf")
    return np.ascontiguousarray(arr, dtype=np.float32)


def write_ply(path: str | os.PathLike, points: np.ndarray, comments: tuple[str, ...] = (), **properties: np.ndarray) -> Path:
    """A binary little-endian PLY of ``points (N, 3)`` with per-point ``properties`` (each
    ``(N,)``: uint8 arrays become ``uchar`` (colours), other integers ``int32``, the rest ``float32``; ``(N, 3)`` arrays become
    three properties ``<name>_x, _y, _z``), written atomically; ``comments`` go into the
    header (e.g. the class names of a ``label`` property). Any PLY viewer opens it."""
    from ...utils.atomic import atomic_write

    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    cols = [pts[:, 0], pts[:, 1], pts[:, 2]]
    for name, a in properties.items():
        a = np.asarray(a)
        if a.shape[0] != len(pts):
            raise ValueError(f"property {name} has {a.shape[0]} rows for {len(pts)} points")
        kind = ("u1" if a.dtype == np.uint8 else "<i4" if np.issubdtype(a.dtype, np.integer) or a.dtype == bool
                else "<f4")  # uint8: uchar (red / green / blue as viewers read them)
        if a.ndim == 2 and a.shape[1] == 3:
            for j, axis in enumerate("xyz"):
                fields.append((f"{name}_{axis}", kind))
                cols.append(a[:, j])
        elif a.ndim == 1:
            fields.append((name, kind))
            cols.append(a)
        else:
            raise ValueError(f"property {name} must be (N,) or (N, 3), got {a.shape}")
    rec = np.empty(len(pts), dtype=fields)
    for (name, _), c in zip(fields, cols):
        rec[name] = c
    ply_type = {"<f4": "float", "<i4": "int", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
              f"element vertex {len(pts)}", *(f"property {ply_type[k]} {n}" for n, k in fields), "end_header"]
    data = ("\n".join(header) + "\n").encode("ascii") + rec.tobytes()
    return atomic_write(path, lambda f: f.write(data))
