"""The ego motion of two scans, measured by ICP, for a network trained with it removed: a
two-frame scene-flow network (``data.flow_ego: remove``, :mod:`meteornet.data.pipeline.ego`), and a
multi-frame segmentation network trained on frames moved into the newest frame's coordinates
(``lidar_seg``'s default, ``data.params.ego_motion: remove``, and ``kitti_seg`` with its poses):
a recording has no poses, so ICP aligns each window's frames (:func:`aligns_frames`,
:func:`into_newest`).

:func:`measure_ego` aligns the first scan onto the second by point-to-point ICP, coarse to fine
(pairs within :data:`COARSE` m, then within :data:`FINE` m: a car at 20 m/s moves 2 m between
two sweeps of a 10 Hz LiDAR); :func:`flow_frames` moves a window's scans into the reference
scan's coordinates by the motions between consecutive scans, and :func:`carried_back` turns the
network's flow there into the flow of the scans' own convention (each point's position in the next
scan's coordinates, minus the point).
"""

from __future__ import annotations

import numpy as np
import torch

from ..data.pipeline.ego import apply_motion, rigid_matrix

#: ICP's pairing distances (m): coarse from the identity, then fine from the coarse motion
COARSE, FINE = 3.0, 0.5
#: neighbours of a normal, and how flat a neighbourhood must be to pair on its plane
NORMAL_K, FLAT = 10, 0.05
#: points of each scan ICP pairs at most (every k-th of a larger scan): point to plane, and the
#: point-to-point stages before it
MAX_POINTS, COARSE_POINTS = 30000, 8000


def _thin(p: np.ndarray, most: int = 0) -> np.ndarray:
    most = most or MAX_POINTS
    return p[:: -(-len(p) // most)] if len(p) > most else p


def measure_ego(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """The rigid motion ``(4, 4)`` float64 that moves the static world of scan ``p1 (N1, 3+)`` onto
    scan ``p2 (N2, 3+)``, both in their own sensor coordinates (finite rows only)."""
    from ..ops.rigid import icp

    a, b = (np.asarray(p[:, :3], np.float64) for p in (p1, p2))
    a, b = (_thin(x[np.isfinite(x).all(1)]) for x in (a, b))
    if len(a) < 3 or len(b) < 3:
        raise ValueError(f"measuring the ego motion by ICP needs 3 points or more in each scan, got {len(a)} and {len(b)}")
    sa, sb = (torch.from_numpy(_thin(x, COARSE_POINTS)) for x in (a, b))  # point to point on fewer points
    R, t = icp(sa, sb, iters=30, max_dist=COARSE)
    R, t = icp(sa, sb, iters=30, max_dist=FINE, init=(R, t))
    return point_to_plane(a, b, rigid_matrix(R.numpy(), t.numpy()))


def _normals(b: np.ndarray, k: int = NORMAL_K) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of scan ``b`` (the smallest principal axis of each point's ``k`` nearest) and
    how flat each neighbourhood is (smallest eigenvalue over the sum: 0 on a plane)."""
    from ..ops import knn

    _, idx = knn(torch.from_numpy(b).float()[None], torch.from_numpy(b).float()[None], k)
    nb = b[idx[0].numpy()]  # (M, k, 3)
    c = nb - nb.mean(1, keepdims=True)
    w, v = np.linalg.eigh(np.einsum("mki,mkj->mij", c, c))
    return v[:, :, 0], w[:, 0] / np.maximum(w.sum(1), 1e-12)


def point_to_plane(a: np.ndarray, b: np.ndarray, m: np.ndarray, iters: int = 15) -> np.ndarray:
    """The motion ``m (4, 4)`` of points ``a`` onto scan ``b`` polished by point-to-plane ICP (pairs
    within :data:`FINE` m on flat patches of ``b``; float64 arrays of xyz):
    point-to-point ICP between two samplings of one surface is pulled towards where the samples
    lie, which on a slow drive is a few centimetres of the motion."""
    from ..ops import knn

    normals, curv = _normals(b)
    flat = curv < FLAT
    dst = torch.from_numpy(b).float()[None]
    for _ in range(iters):
        moved = apply_motion(m, a)
        d2, j = knn(torch.from_numpy(moved).float()[None], dst, 1)
        j = j[0, :, 0].numpy()
        keep = (d2[0, :, 0].numpy() < FINE**2) & flat[j]
        if keep.sum() < 6:
            break
        p, q, n = moved[keep], b[j[keep]], normals[j[keep]]
        A = np.c_[np.cross(p, n), n]  # d(residual)/d(rotation vector, translation)
        r = ((q - p) * n).sum(1)
        x = np.linalg.lstsq(A, r, rcond=None)[0]
        w, dt = x[:3], x[3:]
        th = np.linalg.norm(w)
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / max(th, 1e-300)
        dR = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K if th > 0 else np.eye(3)
        m = rigid_matrix(dR, dt) @ m
        if th < 1e-7 and np.linalg.norm(dt) < 1e-6:
            break
    return m


def into_reference(frames: list[np.ndarray], ref: int,
                   steps: list[np.ndarray] | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Every frame moved into frame ``ref``'s coordinates by the motions between consecutive frames,
    composed; ``steps[t]``: frame ``t`` -> frame ``t + 1`` (measured by ICP here where not given: ``T - 1``
    ICPs). Returns the frames (xyz moved, other columns kept) and each one's motion into ``ref``'s
    coordinates (``ref``'s the identity)."""
    T = len(frames)
    steps = [measure_ego(frames[t], frames[t + 1]) for t in range(T - 1)] if steps is None else list(steps)
    to_ref = [np.eye(4) for _ in range(T)]
    for t in range(ref - 1, -1, -1):
        to_ref[t] = to_ref[t + 1] @ steps[t]
    for t in range(ref + 1, T):
        to_ref[t] = to_ref[t - 1] @ np.linalg.inv(steps[t - 1])
    return [f if t == ref else moved(f, to_ref[t]) for t, f in enumerate(frames)], to_ref


def flow_frames(frames: list[np.ndarray], ref: int,
                steps: list[np.ndarray] | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """A scene-flow network's frames moved into frame ``ref``'s coordinates (:func:`into_reference`)
    and the motion ``ref -> ref + 1`` its flow is carried back through (:func:`carried_back`)."""
    frames, to_ref = into_reference(frames, ref, steps)
    return frames, np.linalg.inv(to_ref[ref + 1])


def carried_back(points: np.ndarray, flow: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """The flow of ``points (N, 3)`` in the scans' convention from ``flow (N, 3)`` found in the
    first scan's coordinates: ``R (p + f) + t - p`` (NaN rows stay NaN)."""
    p = np.asarray(points[:, :3], np.float64)
    return (apply_motion(motion, p + flow) - p).astype(np.float32)


def removes_ego(rc) -> bool:
    """Whether the network of run configuration ``rc`` is a scene-flow network trained with the ego
    motion removed (``data.flow_ego: remove``)."""
    return rc.task == "flow" and rc.data.flow_ego == "remove"


def aligns_frames(rc) -> bool:
    """Whether the network of run configuration ``rc`` (a :class:`meteornet.config.RunConfig`) was
    trained on multi-frame windows moved into the newest frame's coordinates: ``lidar_seg`` with
    ``data.params.ego_motion: remove`` (its default) and ``kitti_seg`` (its OXTS poses)."""
    if rc.task != "seg" or int(rc.num_frames) < 2:
        return False
    if rc.data.name == "lidar_seg":
        return dict(rc.data.params).get("ego_motion", "remove") == "remove"
    return rc.data.name == "kitti_seg"


def moved(frame: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """``frame (N, 3+)`` with its xyz moved by ``motion (4, 4)`` (other columns kept), float32."""
    out = np.array(frame, dtype=np.float32, copy=True)
    out[:, :3] = apply_motion(motion, frame[:, :3].astype(np.float64)).astype(np.float32)
    return out


def into_newest(frames: list[np.ndarray],
                steps: list[np.ndarray] | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """:func:`into_reference` of the newest frame."""
    return into_reference(frames, len(frames) - 1, steps)
