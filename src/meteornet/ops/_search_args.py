"""What the neighbour searches share: the result type of a ball query, the parsing and checking
of the queries' arguments, the full lengths of padded clouds, squared distances, and whether a
result needs its distances recomputed with autograd."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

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



def _lengths_in_full(qlen: Tensor | None, plen: Tensor | None, B: int, M: int, N: int, dev) -> tuple[Tensor, Tensor]:
    """Query and point lengths checked against ``M`` / ``N`` (the ops' value checks), a
    missing one as all rows valid."""
    for name, lens, size in (("query_lengths", qlen, M), ("point_lengths", plen, N)):
        if lens is not None:
            check_int_values(name, lens, 0, size)
    return (qlen if qlen is not None else torch.full((B,), M, dtype=torch.long, device=dev),
            plen if plen is not None else torch.full((B,), N, dtype=torch.long, device=dev))


def _sqdist(a: Tensor, b: Tensor) -> Tensor:
    """Squared distance, summed in the fixed order x, y, z (as the kernels do)."""
    d = a - b
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def _needs_grad(*tensors: Tensor) -> bool:
    return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)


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
