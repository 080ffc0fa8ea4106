"""Rigid motion between two clouds: the least-squares fit of paired points (Kabsch) and
point-to-point ICP, and the backward flow a rigid world would have (what chained-flow grouping
can be given in place of exact flows: an odometry measured from the clouds alone)."""

from __future__ import annotations

import torch
from torch import Tensor

from .knn import knn


def rigid_fit(a: Tensor, b: Tensor, w: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The rotation ``R`` (3, 3) and translation ``t`` (3,) minimising the (weighted) squared
    distances ``|R a_i + t - b_i|`` of paired points ``a``, ``b`` (n, 3) (Kabsch); never a reflection."""
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or len(a) < 3:
        raise ValueError(f"rigid_fit needs two (n >= 3, 3) point sets of one shape, got {tuple(a.shape)} and {tuple(b.shape)}")
    w = torch.ones(len(a), dtype=a.dtype, device=a.device) if w is None else w.to(a.dtype)
    w = w / w.sum().clamp_min(1e-12)
    ca, cb = (w[:, None] * a).sum(0), (w[:, None] * b).sum(0)
    u, _, vt = torch.linalg.svd(((a - ca) * w[:, None]).T @ (b - cb))
    d = torch.sign(torch.linalg.det(vt.T @ u.T))
    R = vt.T @ torch.diag(torch.stack([torch.ones_like(d), torch.ones_like(d), d])) @ u.T
    return R, cb - R @ ca


def icp(src: Tensor, dst: Tensor, iters: int = 40, max_dist: float = 1.0,
        init: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
    """Point-to-point ICP from the identity (or from ``init = (R, t)``): ``R``, ``t`` (float64)
    moving ``src`` (n, 3) onto ``dst`` (m, 3). Each iteration pairs every moved source point with
    its nearest destination point and keeps the pairs closer than ``max_dist`` (m): moving
    objects and surfaces seen in one cloud only fall out. Stops early when fewer than 3 pairs
    remain (returning the motion so far) or nothing changes."""
    if src.ndim != 2 or dst.ndim != 2 or src.shape[1] != 3 or dst.shape[1] != 3:
        raise ValueError(f"icp needs (n, 3) and (m, 3) clouds, got {tuple(src.shape)} and {tuple(dst.shape)}")
    src, dst = src.detach().double().cpu(), dst.detach().double().cpu()
    if init is None:
        R, t = torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    else:
        R, t = init[0].detach().double().cpu().reshape(3, 3), init[1].detach().double().cpu().reshape(3)
    for _ in range(iters):
        moved = src @ R.T + t
        d2, j = knn(moved[None].float(), dst[None].float(), 1)
        keep = d2[0, :, 0] < max_dist**2
        if int(keep.sum()) < 3:
            break
        R_new, t_new = rigid_fit(src[keep], dst[j[0, keep, 0]])
        done = torch.allclose(R_new, R, atol=1e-9) and torch.allclose(t_new, t, atol=1e-7)
        R, t = R_new, t_new
        if done:
            break
    return R, t


def rigid_flow(src: Tensor, dst: Tensor, iters: int = 40, max_dist: float = 1.0, points: Tensor | None = None) -> Tensor:
    """Every point of ``points`` (default ``src``; (m, 3)) moved by the rigid motion :func:`icp`
    finds from ``src`` onto ``dst``, minus the point: ``(m, 3)`` in ``points``' dtype and device."""
    R, t = icp(src, dst, iters, max_dist)
    points = src if points is None else points
    p = points.detach().double().cpu()
    return (p @ R.T + t - p).to(points)


def rigid_backward_flow(points: Tensor, iters: int = 40, max_dist: float = 1.0) -> Tensor:
    """``(B, T, N, 3)``: every point of frame ``t`` moved by the rigid motion ICP finds from frame
    ``t`` to frame ``t-1`` (each frame in its own coordinates), minus the point; frame 0, which has
    no earlier frame here, gets zeros."""
    if points.ndim != 4 or points.shape[-1] != 3:
        raise ValueError(f"rigid_backward_flow needs points (B, T, N, 3), got {tuple(points.shape)}")
    out = torch.zeros_like(points)
    for b in range(points.shape[0]):
        for t in range(1, points.shape[1]):
            out[b, t] = rigid_flow(points[b, t], points[b, t - 1], iters, max_dist)
    return out
