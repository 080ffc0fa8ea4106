"""k nearest neighbours (:func:`knn`, its registered op and :func:`knn_naive`)."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from . import _backend
from ._register import op
from ._search_args import _lengths_in_full, _needs_grad, _sqdist
from ._validate import (
    check_finite,
    check_float,
    check_lengths,
    check_positive_int,
    check_same_device,
    trusted_inputs,
)
from .gather import gather


class KNN(NamedTuple):
    """Result of :func:`knn`: ``dists2 (B, M, k)`` squared distances, ascending and
    differentiable; ``idx (B, M, k)`` int64 indices, ties broken by lower index."""

    dists2: Tensor
    idx: Tensor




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


@op("meteornet::knn")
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
