"""Argoverse 2 scene flow: a pair of consecutive LiDAR sweeps with per-point ground truth, and
the evaluation of the AV2 scene flow challenge.

The conventions are those of the av2-api (``av2.torch.structures.flow.Flow``, the challenge's
``eval.py``): both sweeps in their own ego-vehicle frame (x forward, y left, z up, metres); the
flow of a point of sweep 0 is its position in sweep 1's ego frame minus its position in sweep 0's,
so it includes the ego motion (a static point's flow is ``ego1_SE3_ego0 @ p - p``);
``flow_labels.feather`` holds per point of sweep 0 ``flow_t{x,y,z}_m``, ``classes`` (0:
background, else an object category), ``dynamic`` (moving by >= 5 cm beyond the ego motion) and
``is_ground_0``. The evaluated points are the non-ground points within 50 m in x and y; the
metrics are EPE3D, Acc(0.05) / Acc(0.1) (error below the threshold in metres *or* relative to the
flow), and the "three-way EPE": the mean of the EPE over foreground-dynamic, foreground-static and
background-static points.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

EVAL_RANGE = 50.0  # metres in x and y (the challenge's evaluation mask)
DYNAMIC_THRESHOLD = 0.05  # metres beyond the ego motion
SWEEP_COLUMNS = ("x", "y", "z", "intensity")


def _table(path: Path) -> dict[str, np.ndarray]:
    try:
        import pyarrow.feather as feather
    except ImportError:  # pragma: no cover - the [sensors] extra
        raise ImportError("reading Argoverse 2 needs pyarrow: pip install 'meteornet[sensors]'") from None
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        t = feather.read_table(path)
    except Exception as e:  # noqa: BLE001 - pyarrow's errors on a damaged file, named
        raise ValueError(f"{path} is not a readable feather file ({type(e).__name__}: {e})") from None
    return {c: t[c].to_numpy() for c in t.column_names}


def read_sweep(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(points (N, 3) float32, intensity (N,) float32)`` of one AV2 LiDAR sweep file."""
    p = Path(path)
    table = _table(p)
    missing = [c for c in SWEEP_COLUMNS if c not in table]
    if missing:
        raise ValueError(f"{p}: an Argoverse 2 sweep has columns {', '.join(SWEEP_COLUMNS)}; missing {', '.join(missing)} "
                         f"(it has {', '.join(table)})")
    pts = np.stack([table[c].astype(np.float32) for c in "xyz"], 1)
    return pts, table["intensity"].astype(np.float32)


def quaternion_matrix(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    q = np.array([qw, qx, qy, qz], dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def city_poses(log: Path) -> dict[int, np.ndarray]:
    """``{timestamp_ns: city_SE3_ego (4, 4)}`` of ``city_SE3_egovehicle.feather``."""
    t = _table(log / "city_SE3_egovehicle.feather")
    out = {}
    for i, ts in enumerate(t["timestamp_ns"]):
        m = np.eye(4)
        m[:3, :3] = quaternion_matrix(t["qw"][i], t["qx"][i], t["qy"][i], t["qz"][i])
        m[:3, 3] = [t["tx_m"][i], t["ty_m"][i], t["tz_m"][i]]
        out[int(ts)] = m
    return out


@dataclass
class AV2FlowPair:
    """Two sweeps and the ground truth of the first: ``points1 (N, 3)``, ``points2 (M, 3)``
    (each in its own ego frame), ``flow (N, 3)``, ``classes (N,)``, ``dynamic (N,)``,
    ``is_ground (N,)``, ``ego_motion`` ``ego1_SE3_ego0 (4, 4)``, intensities and timestamps."""

    points1: np.ndarray
    points2: np.ndarray
    flow: np.ndarray
    classes: np.ndarray
    dynamic: np.ndarray
    is_ground: np.ndarray
    ego_motion: np.ndarray
    intensity1: np.ndarray
    intensity2: np.ndarray
    timestamps: tuple[int, int]

    def eval_mask(self) -> np.ndarray:
        """The points the challenge evaluates: not ground, within 50 m in x and y."""
        near = (np.abs(self.points1[:, 0]) <= EVAL_RANGE) & (np.abs(self.points1[:, 1]) <= EVAL_RANGE)
        return near & ~self.is_ground

    def ego_flow(self) -> np.ndarray:
        """The flow of every point if the world were static: ``ego1_SE3_ego0 @ p - p``."""
        R, t = self.ego_motion[:3, :3], self.ego_motion[:3, 3]
        p = self.points1.astype(np.float64)
        return (p @ R.T + t - p).astype(np.float32)


def read_av2_flow_pair(log: str | os.PathLike) -> AV2FlowPair:
    """The first two sweeps of an Argoverse 2 log folder with its ``flow_labels.feather`` (the
    flow of the first sweep) and its ego motion (``ego_motion.npz``, else from the city poses)."""
    log = Path(log)
    lidar = log / "sensors" / "lidar"
    files = sorted((f for f in lidar.glob("*.feather") if f.stem.isdigit()), key=lambda f: int(f.stem))
    if len(files) < 2:
        raise ValueError(f"{log}: an Argoverse 2 scene-flow pair needs two sweeps in sensors/lidar, found {len(files)}")
    (p1, i1), (p2, i2) = read_sweep(files[0]), read_sweep(files[1])
    labels = _table(log / "flow_labels.feather")
    need = ("flow_tx_m", "flow_ty_m", "flow_tz_m", "classes", "dynamic", "is_ground_0")
    missing = [c for c in need if c not in labels]
    if missing:
        raise ValueError(f"{log / 'flow_labels.feather'}: missing columns {', '.join(missing)}")
    flow = np.stack([labels[c] for c in need[:3]], 1).astype(np.float32)
    if len(flow) != len(p1):
        raise ValueError(f"{log / 'flow_labels.feather'} has {len(flow)} rows for the {len(p1)} points of {files[0].name}")
    t0, t1 = int(files[0].stem), int(files[1].stem)
    if (log / "ego_motion.npz").is_file():
        with np.load(log / "ego_motion.npz") as z:
            ego = np.asarray(z["ego_motion"], dtype=np.float64).reshape(4, 4)
    else:
        poses = city_poses(log)
        if t0 not in poses or t1 not in poses:
            raise ValueError(f"{log}: no city pose for sweep {t0 if t0 not in poses else t1} and no ego_motion.npz")
        ego = np.linalg.inv(poses[t1]) @ poses[t0]
    return AV2FlowPair(p1, p2, flow, labels["classes"].astype(np.int64), labels["dynamic"].astype(bool),
                       labels["is_ground_0"].astype(bool), ego, i1, i2, (t0, t1))


def _accuracy(err: np.ndarray, gt_norm: np.ndarray, threshold: float) -> np.ndarray:
    return (err < threshold) | (err / (gt_norm + 1e-10) < threshold)


def av2_flow_metrics(pred: np.ndarray, pair: AV2FlowPair, mask: np.ndarray | None = None) -> dict[str, float]:
    """The AV2 challenge's metrics of ``pred (N, 3)`` on the evaluated points (``mask``, default
    :meth:`AV2FlowPair.eval_mask`): ``epe3d``, ``acc_strict`` (0.05), ``acc_relax`` (0.1), the EPE
    of each of the three buckets and ``epe_three_way`` (their mean), and the buckets' sizes."""
    pred = np.asarray(pred, dtype=np.float64)
    if pred.shape != pair.flow.shape:
        raise ValueError(f"pred must be {pair.flow.shape}, got {pred.shape}")
    m = pair.eval_mask() if mask is None else mask
    gt = pair.flow.astype(np.float64)
    err = np.linalg.norm(pred - gt, axis=1)
    gn = np.linalg.norm(gt, axis=1)
    fg = pair.classes > 0
    buckets = {"foreground_dynamic": fg & pair.dynamic, "foreground_static": fg & ~pair.dynamic,
               "background_static": ~fg & ~pair.dynamic}
    out = {"epe3d": float(err[m].mean()), "acc_strict": float(_accuracy(err, gn, 0.05)[m].mean()),
           "acc_relax": float(_accuracy(err, gn, 0.10)[m].mean()), "num_points": int(m.sum())}
    for name, b in buckets.items():
        sel = b & m
        out[f"epe_{name}"] = float(err[sel].mean()) if sel.any() else float("nan")
        out[f"num_{name}"] = int(sel.sum())
    out["epe_three_way"] = float(np.mean([out[f"epe_{k}"] for k in buckets]))
    return out
