"""Neighbour search: ball query, the Meteor spatiotemporal ball query, and kNN."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from . import _backend
from ._validate import (
    check_choice,
    check_finite,
    check_float,
    check_int_tensor,
    check_int_values,
    check_lengths,
    check_positive_int,
    check_radii,
    check_same_device,
    is_scalar_radius,
    trusted_inputs,
)
from .gather import gather

BALL_MODES = ("nearest", "first")
#: largest frame index accepted (the CPU grid keeps one slab of cells per frame).
MAX_FRAME = 65535


class Neighbors(NamedTuple):
    """Result of a ball query.

    Attributes:
        dists2: ``(B, M, K)`` squared distance of each returned point to the query
            (to the query's position in the point's frame for chained queries).
            Differentiable with respect to both coordinate tensors.
        idx: ``(B, M, K)`` int64 indices into the points. Slots ``>= count`` repeat
            ``idx[..., 0]`` (the nearest, or the first hit in ``"first"`` mode); rows
            with ``count == 0`` hold index 0.
        count: ``(B, M)`` int64 number of real neighbours, ``<= K``.
    """

    dists2: Tensor
    idx: Tensor
    count: Tensor

    @property
    def mask(self) -> Tensor:
        """``(B, M, K)`` bool, True on real neighbours."""
        K = self.idx.shape[-1]
        return torch.arange(K, device=self.idx.device) < self.count.unsqueeze(-1)


class KNN(NamedTuple):
    """Result of :func:`knn`: ``dists2 (B, M, k)`` squared distances, ascending and
    differentiable; ``idx (B, M, k)`` int64 indices, ties broken by lower index."""

    dists2: Tensor
    idx: Tensor


# --------------------------------------------------------------------------- argument handling


class _Query(NamedTuple):
    query: Tensor  # (B, M, Q, 3), Q == 1 or T
    points: Tensor  # (B, N, 3)
    qtime: Tensor  # (B, M) int64
    ptime: Tensor  # (B, N) int64
    qlen: Tensor  # (B,) int64
    plen: Tensor  # (B,) int64
    radii: list[float]
    nsample: int
    by_dist: bool


class _Static(NamedTuple):
    """A query's arguments after the checks that need no tensor values."""

    query: Tensor  # (B, M, Q, 3)
    points: Tensor
    qtime: Tensor | None  # (B, M) int64, None: ball_query (every point in frame 0)
    ptime: Tensor | None
    qlen: Tensor | None
    plen: Tensor | None
    radii: list[float]
    scalar: bool  # one radius for every time offset
    nsample: int
    by_dist: bool
    high: int  # largest frame index allowed


def _parse_static(query, points, radius, nsample, query_time, point_time, query_lengths, point_lengths, mode, temporal):
    check_float("points", points, shape=(None, None, 3), finite=False)
    B, N, _ = points.shape
    if temporal and isinstance(query, Tensor) and query.dim() == 4:
        check_float("query", query, shape=(B, None, None, 3), finite=False)
    else:
        check_float("query", query, shape=(B, None, 3), finite=False)
    M = query.shape[1]
    check_same_device(query=query, points=points, query_time=query_time, point_time=point_time)
    if query.dtype != points.dtype:
        raise TypeError(f"query and points must have one dtype, got {query.dtype} and {points.dtype}")
    radii = check_radii("radius", radius)
    if not temporal and len(radii) != 1:
        raise ValueError(f"radius must be a single float for ball_query, got {len(radii)} values")
    nsample = check_positive_int("nsample", nsample)
    by_dist = check_choice("mode", mode, BALL_MODES) == "nearest"
    dev = points.device
    qtime = ptime = None
    high = 0
    if temporal:
        if query_time is None or point_time is None:
            raise ValueError("spatiotemporal_ball_query needs query_time (B, M) and point_time (B, N)")
        high = query.shape[2] - 1 if query.dim() == 4 else MAX_FRAME  # chained: frames < T
        qtime = check_int_tensor("query_time", query_time, shape=(B, M), high=high, values=False)
        ptime = check_int_tensor("point_time", point_time, shape=(B, N), high=high, values=False)
    if query.dim() == 3:
        query = query.unsqueeze(2)
    qlen = check_lengths("query_lengths", query_lengths, B, M, dev, values=False)
    plen = check_lengths("point_lengths", point_lengths, B, N, dev, values=False)
    return _Static(query, points, qtime, ptime, qlen, plen, radii, temporal and is_scalar_radius(radius), nsample, by_dist, high)


def _lengths_in_full(qlen: Tensor | None, plen: Tensor | None, B: int, M: int, N: int, dev) -> tuple[Tensor, Tensor]:
    """Query and point lengths checked against ``M`` / ``N`` (the ops' value checks), a
    missing one as all rows valid."""
    for name, lens, size in (("query_lengths", qlen, M), ("point_lengths", plen, N)):
        if lens is not None:
            check_int_values(name, lens, 0, size)
    return (qlen if qlen is not None else torch.full((B,), M, dtype=torch.long, device=dev),
            plen if plen is not None else torch.full((B,), N, dtype=torch.long, device=dev))


def _parse_values(s: _Static) -> _Query:
    """The checks of values (run by the op) and the query in full."""
    query, points = s.query, s.points
    B, M = query.shape[:2]
    N = points.shape[1]
    dev = points.device
    check_finite("points", points)
    check_finite("query", query)
    radii = s.radii
    if s.qtime is not None:
        check_int_values("query_time", s.qtime, 0, s.high)
        check_int_values("point_time", s.ptime, 0, s.high)
        qtime, ptime = s.qtime, s.ptime
        if s.scalar:  # one radius for every offset that can occur
            span = max(int(ptime.max()) if ptime.numel() else 0, int(qtime.max()) if qtime.numel() else 0) + 1
            radii = radii * span
    else:
        qtime = torch.zeros((B, M), dtype=torch.long, device=dev)
        ptime = torch.zeros((B, N), dtype=torch.long, device=dev)
    qlen, plen = _lengths_in_full(s.qlen, s.plen, B, M, N, dev)
    return _Query(query, points, qtime, ptime, qlen, plen, radii, s.nsample, s.by_dist)


def _parse(query, points, radius, nsample, query_time, point_time, query_lengths, point_lengths, mode, temporal):
    return _parse_values(_parse_static(query, points, radius, nsample, query_time, point_time, query_lengths,
                                       point_lengths, mode, temporal))


def _query_at_points(query: Tensor, time: Tensor) -> Tensor:
    """(B, M, Q, 3) query positions picked at the frames ``time`` (B, M, K) -> (B, M, K, 3)."""
    if query.shape[2] == 1:
        return query.expand(-1, -1, time.shape[-1], -1)
    return torch.gather(query, 2, time.unsqueeze(-1).expand(-1, -1, -1, 3))


def _sqdist(a: Tensor, b: Tensor) -> Tensor:
    """Squared distance, summed in the fixed order x, y, z (as the kernels do)."""
    d = a - b
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def _needs_grad(*tensors: Tensor) -> bool:
    return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)


def _finish(q: _Query, idx: Tensor, d2: Tensor, count: Tensor) -> Neighbors:
    """Wrap a search result. The search's own distances are returned as they are (they
    are computed by the same formula) unless a gradient is needed or the input is of a
    lower precision than the search; then they are recomputed from the coordinates."""
    if _needs_grad(q.query, q.points) or d2.dtype != q.points.dtype:
        nbr = gather(q.points, idx)  # (B, M, K, 3)
        at = _query_at_points(q.query, gather(q.ptime, idx))  # (B, M, K, 3)
        d2 = _sqdist(nbr, at)
    return Neighbors(d2, idx, count)


def _squared_radii(q: _Query, dtype: torch.dtype, device) -> Tensor:
    r = torch.tensor(q.radii, dtype=dtype, device=device)
    return r * r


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


@torch.library.custom_op("meteornet::ball_query", mutates_args=())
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


# --------------------------------------------------------------------------- kNN


def _parse_knn_static(query, points, k, query_lengths, point_lengths):
    check_float("points", points, shape=(None, None, 3), finite=False)
    B, N, _ = points.shape
    check_float("query", query, shape=(B, None, 3), finite=False)
    check_same_device(query=query, points=points)
    if query.dtype != points.dtype:
        raise TypeError(f"query and points must have one dtype, got {query.dtype} and {points.dtype}")
    k = check_positive_int("k", k)
    M = query.shape[1]
    dev = points.device
    qlen = check_lengths("query_lengths", query_lengths, B, M, dev, values=False)
    plen = check_lengths("point_lengths", point_lengths, B, N, dev, values=False)
    return k, qlen, plen


def _parse_knn_values(query, points, k, qlen, plen):
    """The checks of values (run by the op); returns the lengths in full."""
    B, N, _ = points.shape
    M = query.shape[1]
    dev = points.device
    check_finite("points", points)
    check_finite("query", query)
    qlen, plen = _lengths_in_full(qlen, plen, B, M, N, dev)
    if B and k > int(plen.min()):
        b = int(torch.argmin(plen))
        raise ValueError(f"k={k} exceeds the {int(plen[b])} points of cloud {b}")
    return qlen, plen


def _parse_knn(query, points, k, query_lengths, point_lengths):
    k, qlen, plen = _parse_knn_static(query, points, k, query_lengths, point_lengths)
    return (k, *_parse_knn_values(query, points, k, qlen, plen))


def _knn_dense(query, points, k, qlen, plen, chunk) -> tuple[Tensor, Tensor]:
    B, M = query.shape[:2]
    N = points.shape[1]
    x = points.detach()
    if x.dtype not in (torch.float32, torch.float64):
        x = x.float()
    qq = query.detach().to(x.dtype)
    ar = torch.arange(N, device=x.device)
    bad = (ar >= plen.view(B, 1)).unsqueeze(1)  # (B, 1, N)
    parts = []
    for m0 in range(0, max(M, 1), chunk or max(M, 1)):
        d2 = _sqdist(x.unsqueeze(1), qq[:, m0 : m0 + (chunk or M)].unsqueeze(2))  # (B, m, N)
        d2 = d2.masked_fill(bad, float("inf"))
        parts.append(torch.sort(d2, dim=2, stable=True).indices[..., :k])
    idx = torch.cat(parts, dim=1)[:, :M]
    rows = torch.arange(M, device=x.device).view(1, M, 1) < qlen.view(B, 1, 1)
    idx = torch.where(rows, idx, torch.zeros_like(idx))
    return idx, _sqdist(gather(x, idx), qq.unsqueeze(2))


def _knn_result(query, points, idx, d2, qlen=None):
    """As :func:`_finish`: recompute distances only for a gradient or a lower precision.
    ``qlen``: the caller's query lengths (None when it gave none): padded query rows, which
    both backends already give index 0, get distance 0 too, with no gradient."""
    if _needs_grad(query, points) or d2.dtype != points.dtype:
        with trusted_inputs():
            d2 = _sqdist(gather(points, idx), query.unsqueeze(2))
    if qlen is not None:
        M = query.shape[1]
        pad = torch.arange(M, device=idx.device).view(1, M, 1) >= qlen.to(idx.device).view(-1, 1, 1)
        d2 = torch.where(pad, torch.zeros((), dtype=d2.dtype, device=d2.device), d2)
    return KNN(d2, idx)


def knn(
    query: Tensor,
    points: Tensor,
    k: int,
    *,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    backend: str = "auto",
) -> KNN:
    """The ``k`` nearest points of every query.

    Args:
        query: ``(B, M, 3)``.
        points: ``(B, N, 3)``.
        k: number of neighbours; must not exceed any cloud's valid point count.
        query_lengths, point_lengths: optional ``(B,)`` valid counts; padded points are
            never neighbours, padded query rows get index 0 and distance 0 (no gradient
            flows through them, as PyTorch3D's ``knn_points``).
        backend: ``"auto"``, ``"numba"`` (CPU) or ``"torch"``.

    Returns:
        :class:`KNN` ``(dists2, idx)`` of shape ``(B, M, k)``, ascending by squared
        distance, ties broken by lower index.
    """
    k, qlen, plen = _parse_knn_static(query, points, k, query_lengths, point_lengths)
    _backend.check_backend(backend, points.device)
    idx, d2 = torch.ops.meteornet.knn(query.detach(), points.detach(), qlen, plen, k, backend)
    return _knn_result(query, points, idx, d2, qlen)


@torch.library.custom_op("meteornet::knn", mutates_args=())
def _knn_op(query: Tensor, points: Tensor, query_lengths: Tensor | None, point_lengths: Tensor | None, k: int,
            backend: str) -> tuple[Tensor, Tensor]:
    """The registered op behind :func:`knn`: checks the values, then runs the device's
    kernel. Returns ``idx (B, M, k)`` and ``dists2`` (float64 for float64 input, else
    float32); padded query rows hold index 0."""
    qlen, plen = _parse_knn_values(query, points, k, query_lengths, point_lengths)
    which = _backend.resolve(backend, points.device)
    kd = _backend.kernel_dtype(points.dtype)
    if which == "triton" and points.dtype != torch.float64:
        from . import _triton_kernels as TK

        pts = points.float().contiguous()
        qry = query.float().contiguous()
        zt = torch.zeros((1,), dtype=torch.long, device=pts.device)
        idx, _ = TK.select(qry.unsqueeze(2), zt, qlen.contiguous(), pts, zt, plen.contiguous(),
                           torch.zeros((1,), dtype=torch.float32, device=pts.device), k, ball=False, nearest=True)
        with trusted_inputs():
            d2 = _sqdist(gather(pts, idx), qry.unsqueeze(2))
        return idx, d2
    if which in ("torch", "triton"):
        chunk = _backend.query_chunk(points.shape[0], points.shape[1], 3)
        idx, d2 = _knn_dense(query, points, k, qlen, plen, chunk)
        return idx, d2.to(kd)
    from . import _numba_kernels as K

    B, M = query.shape[:2]
    pts = _backend.to_numpy(points, kd)
    qry = _backend.to_numpy(query, kd)
    idx = torch.empty((B, M, k), dtype=torch.long)
    d2 = torch.empty((B, M, k), dtype=kd)
    idx_np, d2_np = idx.numpy(), d2.numpy()
    max_cells = max(1 << 12, 4 * points.shape[1])
    plen_l, qlen_l = plen.tolist(), qlen.tolist()
    with _backend.choose_kernel(K.knn_cloud, K.knn_cloud_serial, M * k, "knn") as kernel:
        for b in range(B):
            kernel(pts[b], plen_l[b], qry[b], qlen_l[b], k, KNN_POINTS_PER_CELL, max_cells, idx_np[b], d2_np[b])
    return idx, d2


@_knn_op.register_fake
def _(query, points, query_lengths, point_lengths, k, backend):
    B, M = query.shape[:2]
    return (query.new_empty((B, M, k), dtype=torch.long), query.new_empty((B, M, k), dtype=_backend.kernel_dtype(points.dtype)))


#: target mean occupancy of the kNN grid (measured best of 1/2/4/8 in bench_ops.py).
KNN_POINTS_PER_CELL = 2.0


def knn_naive(
    query: Tensor,
    points: Tensor,
    k: int,
    *,
    query_lengths: Tensor | None = None,
    point_lengths: Tensor | None = None,
    backend: str = "auto",
) -> KNN:
    """Reference for :func:`knn`: a dense distance matrix and a stable sort."""
    k, qlen, plen = _parse_knn(query, points, k, query_lengths, point_lengths)
    return _knn_result(query, points, *_knn_dense(query, points, k, qlen, plen, None),
                       None if query_lengths is None else qlen)
