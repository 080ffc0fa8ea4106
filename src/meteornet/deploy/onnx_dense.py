"""The dense searches in standard ONNX operators: one ``(B, M, N)`` distance block per search.

What :mod:`meteornet.deploy.onnx_ops` exported before the block search of
:mod:`meteornet.deploy.onnx_search`; ``translations(search="dense")`` picks them (the same indices,
counts and distances; memory and time grow with queries x points). Kept as the reference the block
search is timed against (``benchmarks/bench_deploy.py --onnx-before``).
"""

from __future__ import annotations

import numpy as np
from onnxscript import opset18 as op

from ..ops.neighbors import MAX_FRAME
from .onnx_graph import _arange, _coords, _ints, _scalar, _sq

_TR = [0, 2, 1]


def _pair_d2(query_xyz, points):
    """query (B, M, 3), points (B, N, 3) -> (B, M, N) squared distances (points - query)."""
    px, py, pz = op.Split(points, num_outputs=3, axis=-1)
    qx, qy, qz = op.Split(query_xyz, num_outputs=3, axis=-1)
    return _sq(op.Sub(op.Transpose(px, perm=_TR), qx), op.Sub(op.Transpose(py, perm=_TR), qy),
               op.Sub(op.Transpose(pz, perm=_TR), qz))


def _col_mask(N, plen):
    """(B, 1, N) True on real points."""
    cols = op.Unsqueeze(op.Unsqueeze(_arange(N), _ints(0)), _ints(0))
    return op.Less(cols, op.Unsqueeze(op.Unsqueeze(plen, _ints(1)), _ints(2)))


def _row_mask(M, qlen):
    """(B, M, 1) True on real query rows."""
    rows = op.Unsqueeze(_arange(M), _ints(0))
    return op.Unsqueeze(op.Less(rows, op.Unsqueeze(qlen, _ints(1))), _ints(2))


def dense_ball_query(query, points, query_time=None, point_time=None, query_lengths=None, point_lengths=None,
               radii=(1.0,), scalar_radius: bool = False, nsample: int = 1, nearest: bool = True, max_frame: int = 0,
               backend: str = "auto"):
    qs = op.Shape(query)  # (B, M, Q, 3)
    Q = op.Slice(qs, _ints(2), _ints(3))
    M = op.Slice(qs, _ints(1), _ints(2))
    ps = op.Shape(points)
    N = op.Slice(ps, _ints(1), _ints(2))
    B = op.Slice(ps, _ints(0), _ints(1))
    BMN = op.Concat(B, M, N, axis=0)
    if point_time is None or max_frame == MAX_FRAME:  # one frame, or direct grouping: the query's own position
        d2 = _pair_d2(op.Squeeze(query, _ints(2)), points)
    else:
        # chained grouping: the query's position in every candidate's frame, (B, M, N) per coordinate
        qx, qy, qz = op.Split(query, num_outputs=3, axis=-1)  # (B, M, Q, 1)
        t = op.Expand(op.Unsqueeze(point_time, _ints(1)), BMN)
        px, py, pz = _coords(points)
        at = [op.GatherElements(op.Expand(op.Squeeze(c, _ints(3)), op.Concat(B, M, Q, axis=0)), t, axis=2)
              for c in (qx, qy, qz)]
        d2 = _sq(op.Sub(op.Unsqueeze(px, _ints(1)), at[0]), op.Sub(op.Unsqueeze(py, _ints(1)), at[1]),
                 op.Sub(op.Unsqueeze(pz, _ints(1)), at[2]))
    r2 = (np.asarray(radii, dtype=np.float32) * np.asarray(radii, dtype=np.float32)).astype(np.float32)
    if point_time is None or scalar_radius:
        inside = op.Less(d2, op.CastLike(op.Constant(value_float=float(r2[0])), d2))
    else:
        table = op.CastLike(op.Constant(value_floats=[*map(float, r2), float("-inf")]), d2)
        dt = op.Abs(op.Sub(op.Unsqueeze(query_time, _ints(2)), op.Unsqueeze(point_time, _ints(1))))
        inside = op.Less(d2, op.Gather(table, op.Min(dt, _ints(len(r2)))))
    if point_lengths is not None:
        inside = op.And(inside, _col_mask(N, point_lengths))
    if query_lengths is not None:
        inside = op.And(inside, _row_mask(M, query_lengths))
    K = nsample
    kk = op.Min(_ints(K), N)
    if nearest:
        key = op.Where(inside, d2, op.CastLike(op.Constant(value_float=float("inf")), d2))
    else:
        ar = op.Expand(op.Unsqueeze(op.Unsqueeze(_arange(N), _ints(0)), _ints(0)), BMN)
        key = op.Where(inside, ar, op.Expand(N, BMN))
    _, take = op.TopK(key, kk, axis=2, largest=0, sorted=1)  # (B, M, min(K, N))
    slot = op.Range(_scalar(0), _scalar(K), _scalar(1))  # (K,)
    cols = op.Min(slot, op.Sub(kk, _ints(1)))
    BMK = op.Concat(B, M, _ints(K), axis=0)
    take = op.GatherElements(take, op.Expand(cols, BMK), axis=2)  # (B, M, K): columns past min(K, N) repeat
    count = op.Min(op.ReduceSum(op.Cast(inside, to=7), _ints(2), keepdims=0), _ints(K))  # (B, M)
    first = op.Slice(take, _ints(0), _ints(1), _ints(2))  # (B, M, 1)
    pad = op.Where(op.Greater(op.Unsqueeze(count, _ints(2)), _ints(0)), first, op.Mul(first, _ints(0)))
    idx = op.Where(op.Less(slot, op.Unsqueeze(count, _ints(2))), take, pad)
    return idx, op.GatherElements(d2, idx, axis=2), count


def dense_knn(query, points, query_lengths=None, point_lengths=None, k: int = 1, backend: str = "auto"):
    d2 = _pair_d2(query, points)  # (B, M, N)
    ps = op.Shape(points)
    N = op.Slice(ps, _ints(1), _ints(2))
    if point_lengths is not None:
        bad = op.Not(_col_mask(N, point_lengths))
        d2 = op.Where(bad, op.CastLike(op.Constant(value_float=float("inf")), d2), d2)
    vals, idx = op.TopK(d2, _ints(k), axis=-1, largest=0, sorted=1)
    if query_lengths is not None:
        M = op.Slice(op.Shape(query), _ints(1), _ints(2))
        real = _row_mask(M, query_lengths)
        idx = op.Where(real, idx, op.Mul(idx, _ints(0)))
    return idx, vals
