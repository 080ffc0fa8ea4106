"""Test-time refinement of a two-frame scene flow by rigid motions (``--refine``).

A street is mostly rigid: the static world moves by the sensor's motion alone, and every car or
person moves as one body. After a network has estimated the flow of the first scan towards the
second, :func:`refine_flow`

1. fits one rigid motion to the network's flow (Kabsch, trimmed: the half of the points it
   fits best, then every point within ``static_tol`` of it) and polishes it by point-to-point
   ICP of those points onto the second scan, then point to plane (the ego motion, measured from
   the scans);
2. finds the bodies that move on their own: the points whose network flow departs from that
   motion by more than ``static_tol``, linked where they lie within ``cluster_radius`` of each
   other and their flows agree to ``static_tol`` (a body's coherent motion links, scattered
   errors do not); every group of at least ``min_cluster`` points gets one rigid motion, fitted
   to the network's flow and polished by ICP onto the second scan, where that lands the group
   clearly nearer the second scan than the static motion does (``ACCEPT``);
3. gives every other point the static motion where it lands on the second scan to within the
   scan's sampling (twice the median gap of the points the motion was fitted to) or at least as
   near as the network's flow does; elsewhere the network's flow stays.

The idea is the test-time refinement of Gojcic et al. (CVPR 2021) without its learned
segmentation: the network decides the moving parts, the scans decide each part's motion. Every
step is geometry on the two scans; no label is read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..ops import ball_query, knn
from ..ops.rigid import icp, rigid_fit


#: a group moves on its own where its own motion lands it clearly nearer the second scan than the
#: static motion: at this fraction of the static motion's mean gap or less (a tie within the
#: sampling, as a network's errors shared by one tile of a scan give, stays static)
ACCEPT = 0.7


@dataclass(frozen=True)
class RefineInfo:
    """What :func:`refine_flow` did: points given the static (ego) motion, groups moved rigidly
    and their points, and the static motion's translation (m)."""

    static: int
    groups: int
    grouped: int
    ego_translation: float


def _near(a: np.ndarray, b: torch.Tensor) -> np.ndarray:
    """Distance (m) from every point of ``a`` to its nearest point of ``b``."""
    d2, _ = knn(torch.from_numpy(np.ascontiguousarray(a, np.float32))[None], b[None], 1)
    return d2[0, :, 0].sqrt().numpy()


def _trimmed_fit(a: np.ndarray, b: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rigid motion of paired points ``a -> b`` that the best-fitting half agrees on, refitted
    to every pair within ``tol`` of it; returns ``R``, ``t`` and the pairs it was fitted to."""
    A, B = torch.from_numpy(a.astype(np.float64)), torch.from_numpy(b.astype(np.float64))
    keep = torch.ones(len(a), dtype=torch.bool)
    for _ in range(4):
        R, t = rigid_fit(A[keep], B[keep])
        r = (A @ R.T + t - B).norm(dim=1)
        keep = r <= max(float(r.median()), tol)
        if int(keep.sum()) < 3:
            keep = r <= float(r.sort().values[min(2, len(r) - 1)])
    R, t = rigid_fit(A[keep], B[keep])
    return R.numpy(), t.numpy(), keep.numpy()


def _polish(src: np.ndarray, dst: torch.Tensor, R: np.ndarray, t: np.ndarray, max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """ICP of ``src`` onto ``dst`` from the motion ``R``, ``t``."""
    R2, t2 = icp(torch.from_numpy(src.astype(np.float64)), dst.double(), iters=30, max_dist=max_dist,
                 init=(torch.from_numpy(R), torch.from_numpy(t)))
    return R2.numpy(), t2.numpy()


def _onto_planes(src: np.ndarray, p2: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The static motion polished point to plane (:func:`meteornet.engine.ego.point_to_plane`):
    point-to-point ICP between two samplings of one surface is pulled towards where the samples lie
    (on the real Argoverse 2 pair 0.047 m of the log's 0.065 m)."""
    from ..data.pipeline.ego import rigid_matrix
    from .ego import point_to_plane

    m = point_to_plane(src, p2[np.isfinite(p2).all(1)], rigid_matrix(R, t))
    return m[:3, :3], m[:3, 3]


def _components(points: np.ndarray, flow: np.ndarray, radius: float, flow_tol: float) -> np.ndarray:
    """Connected components (labels 0..k-1) of the points linked where they lie within
    ``radius`` of each other and their flows differ by less than ``flow_tol``: one body's
    coherent motion links, a flow's scattered errors do not."""
    n = len(points)
    p = torch.from_numpy(np.ascontiguousarray(points, np.float32))[None]
    idx = ball_query(p, p, radius, 16).idx[0]  # (n, 16), padding repeats the nearest (itself)
    f = torch.from_numpy(np.ascontiguousarray(flow, np.float32))
    linked = (f[idx] - f[:, None]).norm(dim=2) < flow_tol
    idx = torch.where(linked, idx, torch.arange(n)[:, None])
    lab = torch.arange(n)
    while True:
        new = torch.minimum(lab[idx].min(dim=1).values, lab)
        new = new[new]  # pointer jumping: a label takes its label's label
        if torch.equal(new, lab):
            break
        lab = new
    return torch.unique(lab, return_inverse=True)[1].numpy()


def check_refinable(task: str, num_frames: int, what: str) -> None:
    """Refuse, naming ``what``, a network whose output the refinement does not apply to: it refines
    a two-frame scene flow."""
    if task != "flow" or num_frames != 2:
        raise ValueError(f"refine applies to two-frame scene-flow networks; {what} is a {task} network "
                         f"on {num_frames} frame(s)")


def refine_flow(p1: np.ndarray, p2: np.ndarray, flow: np.ndarray, *, static_tol: float = 0.3,
                cluster_radius: float = 0.6, min_cluster: int = 20, icp_dist: float = 0.5) -> tuple[np.ndarray, RefineInfo]:
    """The flow ``(N1, 3)`` of ``p1 (N1, 3)`` towards the scan ``p2 (N2, 3)`` (metres, one
    coordinate frame) refined by rigid motions (the module's steps); ``flow`` is the network's
    (NaN rows, points of a tile the network did not run, start from zero flow, which the
    refinement replaces where the scans explain it). Returns the refined flow (float32) and
    :class:`RefineInfo`."""
    p1 = np.asarray(p1, np.float64)
    flow = np.nan_to_num(np.asarray(flow, np.float64), nan=0.0)
    if p1.ndim != 2 or p1.shape[1] != 3 or flow.shape != p1.shape or np.ndim(p2) != 2 or np.shape(p2)[1] != 3:
        raise ValueError(f"refine_flow needs p1 (N, 3), p2 (M, 3) and flow (N, 3); got {p1.shape}, {np.shape(p2)}, {flow.shape}")
    if len(p1) < 3 or len(p2) < 3:
        raise ValueError(f"refine_flow needs at least 3 points in each scan, got {len(p1)} and {len(p2)}")
    dst = torch.from_numpy(np.ascontiguousarray(p2, np.float32))
    R, t, fitted = _trimmed_fit(p1, p1 + flow, static_tol)
    R, t = _polish(p1[fitted], dst, R, t, icp_dist)
    R, t = _onto_planes(p1[fitted], np.asarray(p2, np.float64), R, t)
    rigid = p1 @ R.T + t - p1
    out = flow.copy()
    landed = _near(p1 + rigid, dst)
    # bodies that move on their own: where the network's flow departs from the static motion,
    # coherently over a group of points, and the group's own rigid motion lands it nearer the scan
    moving = np.zeros(len(p1), bool)
    groups = 0
    cand = np.flatnonzero(np.linalg.norm(flow - rigid, axis=1) > static_tol)
    if len(cand) >= min_cluster:
        lab = _components(p1[cand], flow[cand], cluster_radius, static_tol)
        sizes = np.bincount(lab)
        for g in np.flatnonzero(sizes >= min_cluster):
            sel = cand[lab == g]
            a = p1[sel]
            Rg, tg, _ = _trimmed_fit(a, a + flow[sel], static_tol)
            Rg, tg = _polish(a, dst, Rg, tg, min(icp_dist, cluster_radius))
            motion = a @ Rg.T + tg - a
            if _near(a + motion, dst).mean() < ACCEPT * landed[sel].mean():
                out[sel] = motion
                moving[sel] = True
                groups += 1
    # the static world lands on the second scan to within its sampling (twice the median gap of
    # the points the motion was fitted to), or at least as near as the network's flow lands it
    gap = 2.0 * float(np.median(landed[fitted]))
    static = ~moving & (landed <= np.maximum(_near(p1 + flow, dst), gap))
    out[static] = rigid[static]
    grouped = int(moving.sum())
    return out.astype(np.float32), RefineInfo(int(static.sum()), groups, grouped, float(np.linalg.norm(t)))
