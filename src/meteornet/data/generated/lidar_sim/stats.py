"""Statistics of one LiDAR sweep, for comparing generated sweeps with real recordings
(``benchmarks/lidar_realism.py``, docs/lidar_sim.md): how many points, how far, how they spread
over the rings, how many lie on moving things and how far they move.

:func:`sweep_statistics` takes what any sweep has (points in the sensor frame, metres) and what
some have (ring index, a moving mask, the flow to the next sweep and the flow the ego motion
alone would give) and returns a flat dict of floats; absent inputs give NaN entries, so real
and generated sweeps fill the same table.
"""

from __future__ import annotations

import numpy as np

#: range bins (metres, from the sensor) of :func:`sweep_statistics`' shares
RANGE_BINS = (0.0, 10.0, 20.0, 40.0, 80.0, np.inf)
#: moving: the flow beyond the ego motion's is at least this long per sweep (Argoverse 2's
#: ``dynamic`` label: 5 cm between sweeps 0.1 s apart, i.e. 0.5 m/s)
MOVING_THRESHOLD = 0.05


def _bin_name(lo: float, hi: float) -> str:
    return f"range {lo:g}+ m %" if hi == np.inf else f"range {lo:g}-{hi:g} m %"


def sweep_statistics(points: np.ndarray, *, ring: np.ndarray | None = None, num_rings: int | None = None,
                     origin=(0.0, 0.0, 0.0), moving: np.ndarray | None = None, flow: np.ndarray | None = None,
                     ego_flow: np.ndarray | None = None, ground: np.ndarray | None = None) -> dict[str, float]:
    """Statistics of one sweep of ``points (N, 3)`` seen from ``origin`` (the sensor's position
    in the points' frame).

    * ``points``; ``range p10 / p50 / p90 m`` and the share of points per range bin
      (:data:`RANGE_BINS`);
    * with ``ring`` (N,) and ``num_rings``: ``rings with points`` and the median, 10th and 90th
      percentile of the points per ring over all ``num_rings`` rings (empty rings count 0);
    * ``ground %`` with a ``ground`` mask;
    * ``moving %``: with ``moving``, its share; else from ``flow - ego_flow`` longer than
      :data:`MOVING_THRESHOLD` when both are given;
    * with ``flow``: ``flow p50 / p90 m`` (the motion per sweep, ego motion included); with
      ``ego_flow`` too, ``object flow p50 / p90 m`` of ``flow - ego_flow`` on moving points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {p.shape}")
    n = len(p)
    for name, a in (("ring", ring), ("moving", moving), ("ground", ground)):
        if a is not None and len(a) != n:
            raise ValueError(f"{name} has {len(a)} entries for {n} points")
    for name, a in (("flow", flow), ("ego_flow", ego_flow)):
        if a is not None and np.shape(a) != p.shape:
            raise ValueError(f"{name} must have shape {p.shape}, got {np.shape(a)}")
    r = np.linalg.norm(p - np.asarray(origin, dtype=np.float64), axis=1)
    out: dict[str, float] = {"points": float(n)}
    for q in (10, 50, 90):
        out[f"range p{q} m"] = float(np.percentile(r, q))
    for lo, hi in zip(RANGE_BINS[:-1], RANGE_BINS[1:]):
        out[_bin_name(lo, hi)] = 100.0 * float(np.mean((r >= lo) & (r < hi)))
    nan = float("nan")
    if ring is not None:
        ring = np.asarray(ring).astype(np.int64)
        rings = int(num_rings if num_rings is not None else ring.max() + 1)
        if ring.min() < 0 or ring.max() >= rings:
            raise ValueError(f"ring indices must be in [0, {rings}), got {ring.min()} to {ring.max()}")
        per = np.bincount(ring, minlength=rings)
        out["rings with points"] = float(np.count_nonzero(per))
        for q in (10, 50, 90):
            out[f"points per ring p{q}"] = float(np.percentile(per, q))
    else:
        out["rings with points"] = nan
        out.update({f"points per ring p{q}": nan for q in (10, 50, 90)})
    out["ground %"] = 100.0 * float(np.mean(ground)) if ground is not None else nan
    obj = None if flow is None or ego_flow is None else np.asarray(flow, np.float64) - np.asarray(ego_flow, np.float64)
    if moving is None and obj is not None:
        moving = np.linalg.norm(obj, axis=1) >= MOVING_THRESHOLD
    out["moving %"] = 100.0 * float(np.mean(moving)) if moving is not None else nan
    mag = None if flow is None else np.linalg.norm(np.asarray(flow, np.float64), axis=1)
    for q in (50, 90):
        out[f"flow p{q} m"] = float(np.percentile(mag, q)) if mag is not None else nan
    mov = None if obj is None or moving is None or not np.any(moving) else np.linalg.norm(obj[np.asarray(moving, bool)], axis=1)
    for q in (50, 90):
        out[f"object flow p{q} m"] = float(np.percentile(mov, q)) if mov is not None else nan
    return out


__all__ = ["MOVING_THRESHOLD", "RANGE_BINS", "sweep_statistics"]
