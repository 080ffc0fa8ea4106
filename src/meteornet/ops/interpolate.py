"""Inverse-distance-weighted interpolation and the chained-flow rule of MeteorNet."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from ._validate import check_float, check_lengths, check_positive_int, check_same_device, checking_values
from .knn import knn, knn_naive

#: squared distance at or below which a query coincides with a point.
IDW_EPS = 1e-10


def _check_p(p: float) -> float:
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not (p > 0 and math.isfinite(p)):
        raise ValueError(f"p must be a positive finite number, got {p!r}")
    return float(p)


def _parse_idw(query, points, values, k, p):
    check_float("points", points, shape=(None, None, 3))
    B, N, _ = points.shape
    check_float("query", query, shape=(B, None, 3))
    check_float("values", values, shape=(B, N, None))
    check_same_device(query=query, points=points, values=values)
    return check_positive_int("k", k), _check_p(p)


def _weights(d2: Tensor, p: float, eps: float) -> Tensor:
    """Normalised IDW weights from squared distances ``(..., k)``: ``1 / d^p``; a query
    that coincides with points (``d2 <= eps``) takes the mean of those points only."""
    near = d2 <= eps
    w = torch.where(near.any(dim=-1, keepdim=True), near.to(d2.dtype), d2.clamp_min(eps).pow(-p / 2))
    return w / w.sum(dim=-1, keepdim=True)


def _interp(found, values: Tensor, p: float, eps: float) -> Tensor:
    """``sum_j w_ij values[idx_ij]`` as one fused weighted gather-sum (embedding_bag),
    which never materialises the (B, M, k, C) neighbour block: 18x faster than
    gather + multiply + sum at 16384 x 3 x 128 on CPU (benchmarks/bench_ops.py)."""
    w = _weights(found.dists2, p, eps).to(values.dtype)  # (B, M, k)
    B, N, C = values.shape
    M, k = found.idx.shape[1:]
    if B * M == 0:  # no query: embedding_bag refuses an empty bag list
        return values.new_zeros(B, M, C) + 0 * values.sum()
    flat = found.idx
    if B > 1:
        flat = flat + (torch.arange(B, device=flat.device) * N).view(B, 1, 1)
    out = F.embedding_bag(flat.reshape(B * M, k), values.reshape(B * N, C), per_sample_weights=w.reshape(B * M, k), mode="sum")
    return out.view(B, M, C)


def idw_interpolate(
    query: Tensor,
    points: Tensor,
    values: Tensor,
    k: int = 3,
    p: float = 2.0,
    *,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    eps: float = IDW_EPS,
    backend: str = "auto",
) -> Tensor:
    """Inverse-distance-weighted average of the values of the ``k`` nearest points.

    ``out_i = sum_j w_ij v_j / sum_j w_ij`` over the k nearest points ``j`` of query
    ``i``, with ``w_ij = 1 / ||x_j - q_i||^p``. PointNet++ feature propagation uses
    ``k=3, p=2`` (its weights are 1 / squared distance); MeteorNet's flow interpolation
    ``k=2, p=2``. Safe at zero distance: a query within ``sqrt(eps)`` of one or more
    points gets the mean of their values exactly.

    Args:
        query: ``(B, M, 3)``; points ``(B, N, 3)``; values ``(B, N, C)``.
        k: neighbours (<= every cloud's valid point count); p: distance power (> 0).
        query_lengths, point_lengths: optional ``(B,)`` valid counts.
        eps: squared distance below which a query coincides with a point.
        backend: neighbour search backend, as :func:`knn`.

    Returns:
        ``(B, M, C)``, differentiable with respect to ``query``, ``points`` and ``values``.
    """
    k, p = _parse_idw(query, points, values, k, p)
    found = knn(query, points, k, query_lengths=query_lengths, point_lengths=point_lengths, backend=backend)
    return _interp(found, values, p, eps)


def idw_interpolate_naive(
    query: Tensor,
    points: Tensor,
    values: Tensor,
    k: int = 3,
    p: float = 2.0,
    *,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    eps: float = IDW_EPS,
    backend: str = "auto",
) -> Tensor:
    """Reference for :func:`idw_interpolate` (dense kNN)."""
    k, p = _parse_idw(query, points, values, k, p)
    found = knn_naive(query, points, k, query_lengths=query_lengths, point_lengths=point_lengths)
    return _interp(found, values, p, eps)


# --------------------------------------------------------------------------- chained flow


def _parse_chain(points, backward_flow, forward_flow, lengths, k, p):
    check_float("points", points, shape=(None, None, None, 3))
    B, T, N, _ = points.shape
    check_float("backward_flow", backward_flow, shape=(B, T, N, 3))
    if forward_flow is not None:
        check_float("forward_flow", forward_flow, shape=(B, T, N, 3))
    check_same_device(points=points, backward_flow=backward_flow, forward_flow=forward_flow)
    k = check_positive_int("k", k)
    p = _check_p(p)
    if lengths is not None:
        if isinstance(lengths, (list, tuple)):
            lengths = torch.as_tensor(lengths)
        if not isinstance(lengths, Tensor) or tuple(lengths.shape) != (B, T):
            shape = tuple(lengths.shape) if isinstance(lengths, Tensor) else type(lengths).__name__
            raise ValueError(f"lengths must have shape ({B}, {T}), got {shape}")
        for t in range(T):
            check_lengths(f"lengths[:, {t}]", lengths[:, t], B, N, points.device)
        lengths = lengths.long().to(points.device)
    return k, p, lengths


def chain_flow(
    points: Tensor,
    backward_flow: Tensor,
    *,
    forward_flow: Tensor | None = None,
    lengths: Tensor | None = None,
    k: int = 2,
    p: float = 2.0,
    backend: str = "auto",
) -> Tensor:
    """Every point's estimated position in every frame of the window (paper, Sec. 3.2).

    Backward (``s < t``): ``x'(t-1) = x + f(t->t-1)``, then repeatedly
    ``x'(u-1) = x'(u) + f'(u->u-1)`` where ``f'`` is the IDW interpolation (``k``, ``p``)
    of frame ``u``'s backward flow at the virtual point ``x'(u)``. Displacements are
    summed once each: ``x'(t-2) = x + f(t->t-1) + f'(t-1->t-2)``.

    Forward (``s > t``): the same chaining with ``forward_flow`` (``f(t->t+1)``) when it
    is given. Without it, the forward flow of frame ``u`` is estimated by inverting
    frame ``u+1``'s backward flow: the value ``-f_j(u+1->u)`` is interpolated from the
    warped points ``x_j(u+1) + f_j(u+1->u)``, which lie in frame ``u``. (Exact for rigid
    translation; an estimate otherwise.)

    Args:
        points: ``(B, T, N, 3)`` the points of frames ``0..T-1`` (padded per frame).
        backward_flow: ``(B, T, N, 3)``; ``[:, t]`` is ``f(t -> t-1)`` of frame ``t``'s
            points (``[:, 0]`` is ignored).
        forward_flow: optional ``(B, T, N, 3)``; ``[:, t]`` is ``f(t -> t+1)``
            (``[:, T-1]`` is ignored).
        lengths: optional ``(B, T)`` valid points per frame.
        k, p: IDW neighbours and power (paper default ``k=2, p=2``).
        backend: neighbour search backend, as :func:`knn`.

    Returns:
        ``(B, T, N, T, 3)``: ``out[:, t, i, s]`` is the position of point ``i`` of frame
        ``t`` estimated in frame ``s`` (``out[:, t, i, t]`` is the point itself). Flatten
        to ``(B, T * N, T, 3)`` for :func:`spatiotemporal_ball_query`. Differentiable with
        respect to the flows and points. Padded points carry finite placeholder values.
    """
    k, p, lengths = _parse_chain(points, backward_flow, forward_flow, lengths, k, p)
    B, T, N, _ = points.shape
    if T == 0:  # no frame: no position
        return points.new_zeros(B, 0, N, 0, 3)
    lens = (lambda t: None) if lengths is None else (lambda t: lengths[:, t])

    def interp(query, frame_points, values, t):
        return idw_interpolate(query, frame_points, values, k, p, point_lengths=lens(t), backend=backend)

    cols: list[list[Tensor | None]] = [[None] * T for _ in range(T)]  # cols[t][s]: (B, N, 3)
    for t in range(T):
        cols[t][t] = points[:, t]
    # backward: one step u -> u-1 for every source t >= u, all interpolated in one call
    for u in range(T - 1, 0, -1):
        cols[u][u - 1] = points[:, u] + backward_flow[:, u]
        later = list(range(u + 1, T))
        if later:
            q = torch.cat([cols[t][u] for t in later], dim=1)
            step = interp(q, points[:, u], backward_flow[:, u], u).split(N, dim=1)
            for t, f in zip(later, step):
                cols[t][u - 1] = cols[t][u] + f
    # forward: one step u -> u+1 for every source t <= u
    for u in range(T - 1):
        earlier = list(range(u + 1))
        if forward_flow is not None:
            cols[u][u + 1] = points[:, u] + forward_flow[:, u]
            earlier = earlier[:-1]
            src_points, src_values, src_frame = points[:, u], forward_flow[:, u], u
        else:
            src_points = points[:, u + 1] + backward_flow[:, u + 1]
            src_values, src_frame = -backward_flow[:, u + 1], u + 1
        if earlier:
            q = torch.cat([cols[t][u] for t in earlier], dim=1)
            step = interp(q, src_points, src_values, src_frame).split(N, dim=1)
            for t, f in zip(earlier, step):
                cols[t][u + 1] = cols[t][u] + f
    return torch.stack([torch.stack(row, dim=2) for row in cols], dim=1)  # type: ignore[arg-type]


def chain_flow_at(
    points: Tensor,
    backward_flow: Tensor,
    index: Tensor,
    *,
    forward_flow: Tensor | None = None,
    lengths: Tensor | None = None,
    k: int = 2,
    p: float = 2.0,
    backend: str = "auto",
) -> Tensor:
    """:func:`chain_flow` for a subset of the points only: the positions in every frame of
    the points ``index (B, M)`` (flat indices ``t * N + i`` into the frames), i.e.
    ``chain_flow(...).reshape(B, T * N, T, 3)`` gathered at ``index``, with the same
    interpolations (so the same values up to rounding) but ``M * (T - 1)`` interpolated
    queries per direction instead of about ``N * T * (T - 1) / 2``. A Meteor module needs
    the positions of its FPS centres only: at T=4, B=1, 8192 points per frame and 2048
    centres this is 12x fewer queries. Returns ``(B, M, T, 3)``; differentiable like
    :func:`chain_flow`."""
    k, p, lengths = _parse_chain(points, backward_flow, forward_flow, lengths, k, p)
    B, T, N, _ = points.shape
    if not isinstance(index, Tensor) or index.dim() != 2 or index.shape[0] != B or index.dtype not in (torch.int32, torch.int64):
        raise ValueError(f"index must be an integer tensor of shape ({B}, M), got "
                         f"{tuple(index.shape) if isinstance(index, Tensor) else type(index).__name__}")
    index = index.long().to(points.device)
    if index.numel() and checking_values() and (int(index.min()) < 0 or int(index.max()) >= T * N):
        raise ValueError(f"index holds values outside [0, {T * N}) (flat indices t * N + i)")
    if T == 0:  # no frame (and so no index): no position
        return points.new_zeros(B, index.shape[1], 0, 3)
    lens = (lambda t: None) if lengths is None else (lambda t: lengths[:, t])

    def interp(query, frame_points, values, t):
        return idw_interpolate(query, frame_points, values, k, p, point_lengths=lens(t), backend=backend)

    def take(a: Tensor) -> Tensor:  # (B, T, N, 3) -> (B, M, 3) at index
        return torch.gather(a.reshape(B, T * N, 3), 1, index.unsqueeze(-1).expand(-1, -1, 3))

    tq = (index // N).unsqueeze(-1)  # (B, M, 1) frame of every query
    x = take(points)
    own_b = take(backward_flow)
    own_f = take(forward_flow) if forward_flow is not None else None
    pos = [x] * T  # pos[s]: position in frame s (x where not yet defined)
    for u in range(T - 1, 0, -1):  # backward, frame u -> u-1
        nxt = x + own_b
        if torch.compiler.is_compiling() or bool((tq > u).any()):  # (a traced graph takes both branches)
            nxt = torch.where(tq > u, pos[u] + interp(pos[u], points[:, u], backward_flow[:, u], u), nxt)
        pos[u - 1] = torch.where(tq >= u, nxt, pos[u - 1])
    for u in range(T - 1):  # forward, frame u -> u+1
        if forward_flow is not None:
            nxt = x + own_f
            if torch.compiler.is_compiling() or bool((tq < u).any()):
                nxt = torch.where(tq < u, pos[u] + interp(pos[u], points[:, u], forward_flow[:, u], u), nxt)
        else:
            src = points[:, u + 1] + backward_flow[:, u + 1]
            nxt = pos[u] + interp(pos[u], src, -backward_flow[:, u + 1], u + 1)
        pos[u + 1] = torch.where(tq <= u, nxt, pos[u + 1])
    return torch.stack(pos, dim=2)


def chain_flow_naive(
    points: Tensor,
    backward_flow: Tensor,
    *,
    forward_flow: Tensor | None = None,
    lengths: Tensor | None = None,
    k: int = 2,
    p: float = 2.0,
    backend: str = "auto",
) -> Tensor:
    """Reference for :func:`chain_flow`: every (t, s) pair chained on its own, one
    frame step at a time, with the dense interpolation."""
    k, p, lengths = _parse_chain(points, backward_flow, forward_flow, lengths, k, p)
    B, T, N, _ = points.shape
    out = points.new_zeros((B, T, N, T, 3))
    for t in range(T):
        for s in range(T):
            x = points[:, t]
            u = t
            while u != s:
                plen = None if lengths is None else lengths[:, u]
                if s < t:  # step u -> u-1 with frame u's backward flow
                    if u == t:
                        f = backward_flow[:, u]
                    else:
                        f = idw_interpolate_naive(x, points[:, u], backward_flow[:, u], k, p, point_lengths=plen)
                    u -= 1
                else:  # step u -> u+1
                    if forward_flow is not None:
                        if u == t:
                            f = forward_flow[:, u]
                        else:
                            f = idw_interpolate_naive(x, points[:, u], forward_flow[:, u], k, p, point_lengths=plen)
                    else:
                        plen = None if lengths is None else lengths[:, u + 1]
                        warped = points[:, u + 1] + backward_flow[:, u + 1]
                        f = idw_interpolate_naive(x, warped, -backward_flow[:, u + 1], k, p, point_lengths=plen)
                    u += 1
                x = x + f
            out[:, t, :, s] = x
    return out
