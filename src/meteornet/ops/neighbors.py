"""Neighbour search: ball query and the Meteor spatiotemporal ball query (kNN: :mod:`meteornet.ops.knn`,
re-exported here)."""

from __future__ import annotations

import torch
from torch import Tensor

from . import _backend
from ._register import op
from ._search_args import (  # noqa: F401 - Neighbors, BALL_MODES, MAX_FRAME re-exported
    BALL_MODES,
    MAX_FRAME,
    Neighbors,
    _Query,
    _Static,
    _finish,
    _lengths_in_full,
    _needs_grad,
    _parse,
    _parse_static,
    _parse_values,
    _query_at_points,
    _sqdist,
    _squared_radii,
)
from ._validate import trusted_inputs
from .gather import gather

# --------------------------------------------------------------------------- dense (torch) core


def _dense_block(q: _Query, m0: int, m1: int) -> tuple[Tensor, Tensor, Tensor]:
    """Exact neighbours of queries m0:m1 by a dense (B, m, N) comparison."""
    B, N = q.points.shape[:2]
    x = q.points.detach()
    if x.dtype not in (torch.float32, torch.float64):
        x = x.float()
    qq = q.query[:, m0:m1].detach().to(x.dtype)  # (B, m, Q, 3)
    m = qq.shape[1]
    if qq.shape[2] == 1:
        pos = qq  # broadcasts over N
    else:
        pos = torch.gather(qq, 2, q.ptime.view(B, 1, N, 1).expand(B, m, N, 3))
    d2 = _sqdist(x.unsqueeze(1), pos)  # (B, m, N)
    dt = (q.qtime[:, m0:m1].unsqueeze(2) - q.ptime.unsqueeze(1)).abs()  # (B, m, N)
    r2 = _squared_radii(q, x.dtype, x.device)
    R = r2.shape[0]
    r2x = torch.cat([r2, r2.new_full((1,), -float("inf"))])
    inside = d2 < r2x[dt.clamp(max=R)]
    ar = torch.arange(N, device=x.device)
    qrow = torch.arange(m0, m1, device=x.device)
    inside &= (ar < q.plen.view(B, 1, 1)) & (qrow.view(1, m, 1) < q.qlen.view(B, 1, 1))
    K = q.nsample
    if q.by_dist:
        key = torch.where(inside, d2, torch.full_like(d2, float("inf")))
        order = torch.sort(key, dim=2, stable=True).indices
    else:
        key = torch.where(inside, ar.expand_as(d2), torch.full_like(dt, N))
        order = torch.sort(key, dim=2).indices
    count = inside.sum(dim=2).clamp(max=K)
    take = order[..., :K]
    if take.shape[-1] < K:
        take = torch.cat([take, take[..., :1].expand(-1, -1, K - take.shape[-1])], dim=-1)
    slot = torch.arange(K, device=x.device)
    pad = torch.where(count > 0, take[..., 0], torch.zeros_like(count)).unsqueeze(-1)
    idx = torch.where(slot < count.unsqueeze(-1), take, pad)
    return idx, d2.gather(2, idx), count


def _dense(q: _Query, chunk: int | None) -> tuple[Tensor, Tensor, Tensor]:
    B, M = q.query.shape[:2]
    if M == 0 or chunk is None or chunk >= M:
        return _dense_block(q, 0, M)
    parts = [_dense_block(q, m0, min(m0 + chunk, M)) for m0 in range(0, M, chunk)]
    return tuple(torch.cat([p[i] for p in parts], dim=1) for i in range(3))  # type: ignore[return-value]


def _numba(q: _Query) -> tuple[Tensor, Tensor, Tensor]:
    from . import _numba_kernels as K

    B, M = q.query.shape[:2]
    N = q.points.shape[1]
    kd = _backend.kernel_dtype(q.points.dtype)
    pts = _backend.to_numpy(q.points, kd)
    qry = _backend.to_numpy(q.query, kd)
    r2 = _squared_radii(q, kd, "cpu").numpy()
    ptime = _backend.to_numpy(q.ptime)
    qtime = _backend.to_numpy(q.qtime)
    idx = torch.empty((B, M, q.nsample), dtype=torch.long)
    d2 = torch.empty((B, M, q.nsample), dtype=kd)
    count = torch.empty((B, M), dtype=torch.long)
    idx_np, d2_np, cnt_np = idx.numpy(), d2.numpy(), count.numpy()
    max_cells = max(1 << 15, 8 * N)
    plen, qlen = q.plen.tolist(), q.qlen.tolist()
    with _backend.choose_kernel(K.ball_query_cloud, K.ball_query_cloud_serial, M * q.nsample * len(q.radii), "ball") as kernel:
        for b in range(B):
            kernel(
                pts[b], ptime[b], plen[b], qry[b], qtime[b], qlen[b],
                r2, q.nsample, q.by_dist, max_cells, idx_np[b], d2_np[b], cnt_np[b],
            )
    return idx, d2, count


def _search(q: _Query, backend: str) -> tuple[Tensor, Tensor, Tensor]:
    if q.points.shape[1] == 0:
        raise ValueError("points must hold at least one point (got N = 0)")
    which = _backend.resolve(backend, q.points.device)
    if which == "numba":
        idx, d2, count = _numba(q)
    elif which == "triton" and q.points.dtype != torch.float64:
        idx, d2, count = _triton(q)
    else:
        idx, d2, count = _dense(q, _backend.query_chunk(q.points.shape[0], q.points.shape[1], 3))
    return idx, d2.to(_backend.kernel_dtype(q.points.dtype)), count


def _run(s: _Static, backend: str) -> Neighbors:
    """Run the registered op on the statically checked query ``s``, then wrap its result."""
    _backend.check_backend(backend, s.points.device)
    idx, d2, count = torch.ops.meteornet.ball_query(
        s.query.detach(), s.points.detach(), s.qtime, s.ptime, s.qlen, s.plen, s.radii, s.scalar, s.nsample, s.by_dist,
        s.high, backend)
    B, N = s.points.shape[:2]
    q = _Query(s.query, s.points, s.qtime if s.qtime is not None else idx.new_zeros(B, s.query.shape[1]),
               s.ptime if s.ptime is not None else idx.new_zeros(B, N), s.qlen, s.plen, s.radii, s.nsample, s.by_dist)
    return _finish(q, idx, d2, count)


@op("meteornet::ball_query")
def _ball_op(query: Tensor, points: Tensor, query_time: Tensor | None, point_time: Tensor | None,
             query_lengths: Tensor | None, point_lengths: Tensor | None, radii: list[float], scalar_radius: bool,
             nsample: int, nearest: bool, max_frame: int, backend: str) -> tuple[Tensor, Tensor, Tensor]:
    """The registered op behind :func:`ball_query` and :func:`spatiotemporal_ball_query`
    (``query (B, M, Q, 3)``; times None: one frame): checks the values, then runs the
    device's kernel. Returns ``idx (B, M, K)``, ``dists2`` (float64 for float64 input,
    else float32) and ``count (B, M)``."""
    s = _Static(query, points, query_time, point_time, query_lengths, point_lengths, list(radii), scalar_radius, nsample,
                nearest, max_frame)
    return _search(_parse_values(s), backend)


@_ball_op.register_fake
def _(query, points, query_time, point_time, query_lengths, point_lengths, radii, scalar_radius, nsample, nearest,
      max_frame, backend):
    B, M = query.shape[:2]
    return (query.new_empty((B, M, nsample), dtype=torch.long),
            query.new_empty((B, M, nsample), dtype=_backend.kernel_dtype(points.dtype)),
            query.new_empty((B, M), dtype=torch.long))


def _triton(q: _Query) -> tuple[Tensor, Tensor, Tensor]:
    from . import _triton_kernels as TK

    pts = q.points.detach().float().contiguous()
    qry = q.query.detach().float().contiguous()
    r2 = _squared_radii(q, torch.float32, pts.device).contiguous()
    idx, count = TK.select(qry, q.qtime.contiguous(), q.qlen.contiguous(), pts, q.ptime.contiguous(),
                           q.plen.contiguous(), r2, q.nsample, ball=True, nearest=q.by_dist)
    with trusted_inputs():
        d2 = _sqdist(gather(pts, idx), _query_at_points(qry, gather(q.ptime, idx)))
    return idx, d2, count


# --------------------------------------------------------------------------- public API


def ball_query(
    query: Tensor,
    points: Tensor,
    radius: float,
    nsample: int,
    *,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    mode: str = "nearest",
    backend: str = "auto",
) -> Neighbors:
    """Points within ``radius`` (strictly: ``||p - q|| < radius``) of every query.

    Args:
        query: ``(B, M, 3)`` query positions.
        points: ``(B, N, 3)`` candidate points.
        radius: positive float.
        nsample: ``K``, the most neighbours returned per query.
        query_lengths, point_lengths: optional ``(B,)`` valid counts (the rest is
            padding: padded points are never neighbours, padded queries get count 0).
        mode: ``"nearest"`` (default) keeps the ``K`` nearest inside the ball, ascending
            by distance with ties broken by index, so the result does not depend on point
            order; ``"first"`` keeps the ``K`` smallest indices inside the ball, ascending,
            which is the original PointNet++/MeteorNet kernel.
        backend: ``"auto"``, ``"numba"`` (CPU) or ``"torch"``.

    Returns:
        :class:`Neighbors` ``(dists2, idx, count)``; padded slots repeat ``idx[..., 0]``.
    """
    return _run(_parse_static(query, points, radius, nsample, None, None, query_lengths, point_lengths, mode, False), backend)


def spatiotemporal_ball_query(
    query: Tensor,
    points: Tensor,
    radius: float | list[float] | Tensor,
    nsample: int,
    *,
    query_time: Tensor,
    point_time: Tensor,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    mode: str = "nearest",
    backend: str = "auto",
) -> Neighbors:
    """The Meteor neighbourhood: ball query with a radius per time offset.

    Candidate ``j`` (frame ``t' = point_time[j]``) is a neighbour of query ``i`` (frame
    ``t = query_time[i]``) iff ``||x_j - q_i(t')|| < radius[|t' - t|]``; offsets with
    ``|t' - t| >= len(radius)`` never are. A single float radius applies to every offset.

    * Direct grouping (the paper's N_d): ``query (B, M, 3)``, ``q_i(t') = q_i``, and the
      radius list grows with ``|t' - t|``.
    * Chained-flow grouping (the paper's N_c): ``query (B, M, T, 3)`` holds the query's
      estimated position in every frame (e.g. from :func:`chain_flow`), and candidate
      ``j`` is compared with ``query[:, i, t']``. ``point_time`` must then be ``< T``.

    Args:
        query: ``(B, M, 3)`` or ``(B, M, T, 3)``.
        points: ``(B, N, 3)``, e.g. all frames of a sequence flattened to ``N = T * n``.
        radius: float, sequence of floats or 1-D tensor indexed by ``|t' - t|``.
        nsample: ``K``, the most neighbours per query (in total over all frames).
        query_time: ``(B, M)`` integer frame of every query (>= 0).
        point_time: ``(B, N)`` integer frame of every point (>= 0).
        query_lengths, point_lengths, mode, backend: as :func:`ball_query`. In
            ``"nearest"`` mode the neighbours are ranked by their spatial distance to
            ``q_i(t')``.

    Returns:
        :class:`Neighbors` ``(dists2, idx, count)``.
    """
    return _run(_parse_static(query, points, radius, nsample, query_time, point_time, query_lengths, point_lengths, mode, True),
                backend)


def ball_query_naive(
    query: Tensor,
    points: Tensor,
    radius: float,
    nsample: int,
    *,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    mode: str = "nearest",
    backend: str = "auto",
) -> Neighbors:
    """Reference for :func:`ball_query`: one dense comparison of every pair."""
    q = _parse(query, points, radius, nsample, None, None, query_lengths, point_lengths, mode, False)
    return _finish(q, *_dense(q, None))


def spatiotemporal_ball_query_naive(
    query: Tensor,
    points: Tensor,
    radius: float | list[float] | Tensor,
    nsample: int,
    *,
    query_time: Tensor,
    point_time: Tensor,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    mode: str = "nearest",
    backend: str = "auto",
) -> Neighbors:
    """Reference for :func:`spatiotemporal_ball_query`: one dense comparison of every pair."""
    q = _parse(query, points, radius, nsample, query_time, point_time, query_lengths, point_lengths, mode, True)
    return _finish(q, *_dense(q, None))


from .knn import KNN, knn, knn_naive  # noqa: E402,F401 - re-exported (kNN lives in knn.py)
