"""SemanticKITTI sequences in the official layout, for scoring a segmentation network on real
labelled LiDAR (``meteornet eval --labelled``).

A sequence folder (``sequences/XX/``, or any folder holding both) has ``velodyne/NNNNNN.bin``
(float32 x, y, z, reflectance) and ``labels/NNNNNN.label`` (uint32 per point: the semantic id in
the low 16 bits, the instance in the high 16), and may have ``poses.txt`` (one 3 x 4 pose of the
left camera per frame, row-major), ``calib.txt`` (``Tr:``, velodyne -> left camera) and
``times.txt``. A frame's pose in velodyne coordinates is ``inv(Tr) @ P_t @ Tr``.

SemanticKITTI's ids map to SYNTHIA's 12 classes (the classes of MeteorNet-seg on Synthia and of
the generated LiDAR streets) by :data:`TO_SYNTHIA`, by name: every vehicle (car, bus, truck,
other vehicle, moving or not) is ``car``; bicycle, motorcycle and their riders ``bicycle``; person
``pedestrian``; road and parking ``road``; lane marking ``lanemarking``; vegetation, trunk and
terrain ``vegetation``; building, sidewalk, fence, pole and traffic sign as named. SemanticKITTI
has no traffic light; unlabelled, outlier, on-rails, other-ground, other-structure and
other-object points are not scored.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: SemanticKITTI semantic id -> SYNTHIA class name (see the module doc)
TO_SYNTHIA = {
    10: "car", 13: "car", 18: "car", 20: "car", 252: "car", 257: "car", 258: "car", 259: "car",
    11: "bicycle", 15: "bicycle", 31: "bicycle", 32: "bicycle", 253: "bicycle", 255: "bicycle",
    30: "pedestrian", 254: "pedestrian", 40: "road", 44: "road", 48: "sidewalk", 50: "building", 51: "fence",
    60: "lanemarking", 70: "vegetation", 71: "vegetation", 72: "vegetation", 80: "pole", 81: "traffic_sign",
}


def _key(name: str) -> str:
    return name.lower().replace(" ", "").replace("_", "").replace("-", "")


def class_map(classes: list[str]) -> dict[int, int]:
    """SemanticKITTI id -> index into ``classes`` (a network's class names), for the ids whose
    SYNTHIA class the network has; refused when it has none of them."""
    index = {_key(c): i for i, c in enumerate(classes)}
    out = {sk: index[_key(n)] for sk, n in TO_SYNTHIA.items() if _key(n) in index}
    if not out:
        raise ValueError(f"the network's classes ({', '.join(classes)}) share none with SemanticKITTI's mapped to "
                         f"SYNTHIA's ({', '.join(sorted(set(TO_SYNTHIA.values())))})")
    return out


def is_sequence(p: Path) -> bool:
    return (p / "velodyne").is_dir() and (p / "labels").is_dir()


def sequence_folders(path: str | os.PathLike) -> list[Path]:
    p = Path(path)
    if not p.is_dir():
        return []
    if is_sequence(p):
        return [p]
    for base in (p / "sequences", p):
        found = sorted(d for d in base.iterdir() if d.is_dir() and is_sequence(d)) if base.is_dir() else []
        if found:
            return found
    return []


def read_labels(path: Path, n: int) -> np.ndarray:
    """The semantic ids ``(n,)`` of a ``.label`` file (its instance bits dropped)."""
    raw = np.fromfile(path, dtype="<u4")
    if len(raw) != n:
        raise ValueError(f"{path}: {len(raw)} labels for the {n} points of its .bin")
    return (raw & 0xFFFF).astype(np.int64)


def _matrices(path: Path) -> list[np.ndarray]:
    rows = np.loadtxt(path, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f"{path}: {rows.shape[1]} numbers per line; a pose is 12 (3 x 4, row-major)")
    out = []
    for r in rows:
        m = np.eye(4)
        m[:3] = r.reshape(3, 4)
        out.append(m)
    return out


def velodyne_poses(folder: Path) -> list[np.ndarray] | None:
    """Each frame's pose in velodyne coordinates (``inv(Tr) @ P_t @ Tr``), or None without
    ``poses.txt`` (``calib.txt`` missing: ``Tr`` = identity, said by the caller)."""
    if not (folder / "poses.txt").is_file():
        return None
    poses = _matrices(folder / "poses.txt")
    tr = np.eye(4)
    calib = folder / "calib.txt"
    if calib.is_file():
        for line in calib.read_text().splitlines():
            if line.startswith("Tr:"):
                tr[:3] = np.array(line.split()[1:], dtype=np.float64).reshape(3, 4)
    inv = np.linalg.inv(tr)
    return [inv @ p @ tr for p in poses]


def read_sequence(folder: Path) -> tuple[list[Path], list[Path], list[np.ndarray] | None]:
    """The ``.bin`` frames, their ``.label`` files and the poses (or None) of one sequence."""
    bins = sorted((folder / "velodyne").glob("*.bin"))
    if not bins:
        raise ValueError(f"{folder / 'velodyne'} holds no .bin frames")
    labels = [folder / "labels" / f"{b.stem}.label" for b in bins]
    missing = [lb.name for lb in labels if not lb.is_file()]
    if missing:
        raise ValueError(f"{folder / 'labels'} lacks {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    poses = velodyne_poses(folder)
    if poses is not None:
        if not all(b.stem.isdigit() for b in bins):
            raise ValueError(f"{folder / 'velodyne'}: frames named by their number (000000.bin ...) match poses.txt's lines")
        if len(poses) <= max(int(b.stem) for b in bins):
            raise ValueError(f"{folder / 'poses.txt'} has {len(poses)} poses; its frames reach {bins[-1].stem}")
        poses = [poses[int(b.stem)] for b in bins]
    return bins, labels, poses
