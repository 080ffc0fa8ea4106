"""The ball query in standard ONNX operators, touching only each block of centres' candidates.

A dense search computes every centre x point distance (``(B, M, N)``: 33.5 M pairs at 2,048 x
16,384) where a centre's neighbours are a few per cent of the points. Here the centres are sorted
by the (x, y) cell they lie in (cells that hold about :data:`BLOCK` centres, columns in serpentine
order) and cut into blocks of :data:`BLOCK` consecutive centres; every block takes the points inside
its bounding box grown by the largest radius (a strip of the cloud's x order, then y and z),
in the points' own order; the blocks, sorted by their candidate count, go in a few runs
(`onnx_blocks.GROUP_ENDS`), each padded to its own fullest block's count; then the block x candidates
distances, the radius test (the spatiotemporal query's radius of each pair by its frame offset,
one ``Gather`` from a table) and ``TopK`` exactly as the dense search does them, for all blocks
of a run in one tensor (no loop). Every point within a radius of a centre lies in its block's box, the
candidates keep the points' order, and the distances are the same float operations on the same
values: the indices (ties included), counts and distances equal the dense search's, whatever
order the sort gives (it decides only how small the boxes are, so how much work it is: a block
whose centres lie far apart costs up to a dense block). The blocks' results are put back in the
centres' order by the inverse of the sort.
"""

from __future__ import annotations

import numpy as np
from onnxscript import opset18 as op

from .onnx_blocks import BLOCK, _box, _candidates, _Group, _groups, _lengths_mask, _scatter_groups, _sort_blocks
from .onnx_graph import _arange, _ints, _scalar, _sq


#: the largest frame offset |t' - t| the spatiotemporal ball query's graph takes (times further
#: apart are refused by ONNX Runtime: an index out of bounds)
MAX_OFFSET = 1023


def _offset_table(r2) -> list[float]:
    """The squared radius of every signed frame offset ``-MAX_OFFSET .. MAX_OFFSET``, read by
    ``Gather`` at the offset itself (a negative one counts from the end): ``r2[|dt|]``, ``-inf``
    from ``len(r2)`` on (no point is inside)."""
    side = [float(r2[k]) if k < len(r2) else float("-inf") for k in range(MAX_OFFSET + 1)]
    return side + side[:0:-1]


def _offsets_checked(qt, query_time, point_time):
    """``qt`` unchanged where every time lies within :data:`MAX_OFFSET` of every other; else the graph
    fails there (a ``Gather`` out of bounds), instead of reading the radius table where it wraps."""
    lo = op.Min(op.ReduceMin(query_time, keepdims=0), op.ReduceMin(point_time, keepdims=0))
    span = op.Sub(op.Max(op.ReduceMax(query_time, keepdims=0), op.ReduceMax(point_time, keepdims=0)), lo)
    at = op.Where(op.Greater(span, _scalar(MAX_OFFSET)), _scalar(1 << 40), _scalar(0))
    return op.Add(qt, op.Mul(op.Gather(op.Constant(value_ints=[0]), at, axis=0), _scalar(0)))


def _coords_row(cp):
    """(nb, S, 3) -> three (nb, 1, S)."""
    return tuple(op.Unsqueeze(op.Squeeze(c, _ints(2)), _ints(1)) for c in op.Split(cp, num_outputs=3, axis=2))


def _d2(cx, cy, cz, ax, ay, az):
    """Squared distances ``(point - centre)``, summed x, y, z: the kernels' float operations."""
    return _sq(op.Sub(cx, ax), op.Sub(cy, ay), op.Sub(cz, az))


def _pick(cand, take, width, nb):
    """The flat rows ``cand (nb, width)`` at the positions ``take (nb, C, K)``."""
    row0 = op.Unsqueeze(op.Mul(op.Unsqueeze(_arange(nb), _ints(1)), width), _ints(2))  # (nb, 1, 1)
    return op.Gather(op.Reshape(cand, _ints(-1)), op.Add(take, row0), axis=0)


def _ball_block_stage(gr: _Group, qpos, qreal, qt, base, flat_pts, point_time, r2, timed: bool, chained: bool,
                      nsample: int, nearest: bool):
    """One group's blocks: the block x candidates distances, the radius test and ``TopK`` as the dense
    search does them. Returns the picks ``(g, C, K)`` within the cloud and the counts ``(g, C)``."""
    three = _ints(3)
    shape = op.Concat(gr.g, _ints(BLOCK), axis=0)
    cand, real, width = gr.cand, gr.real, gr.width
    qpos = op.Gather(qpos, gr.gid, axis=0)  # (g, C, Q, 3)
    qreal = op.Gather(qreal, gr.gid, axis=0)
    base = op.Gather(base, gr.gid, axis=0)
    cx, cy, cz = _coords_row(op.Gather(flat_pts, cand, axis=0))  # (g, 1, width)
    if chained:  # the centre's position in each candidate's frame
        fr = op.Gather(op.Reshape(point_time, _ints(-1)), cand, axis=0)  # (g, width)
        at = op.GatherElements(qpos, op.Expand(op.Unsqueeze(op.Unsqueeze(fr, _ints(1)), _ints(3)),
                                               op.Concat(shape, width, three, axis=0)), axis=2)
    else:
        at = op.Slice(qpos, _ints(0), _ints(1), _ints(2))  # (g, C, 1, 3)
    d2 = _d2(cx, cy, cz, *(op.Squeeze(c, _ints(3)) for c in op.Split(at, num_outputs=3, axis=3)))  # (g, C, width)
    if timed:
        # every pair's squared radius by its signed frame offset in one int32 Sub and one Gather: the
        # table holds r2[|dt|] at dt (a negative dt from the end, as Gather reads it), -inf past the radii
        ct = op.Unsqueeze(op.Cast(op.Gather(op.Reshape(point_time, _ints(-1)), cand, axis=0), to=6), _ints(1))
        qt = op.Unsqueeze(op.Cast(op.Gather(qt, gr.gid, axis=0), to=6), _ints(2))  # (g, C, 1), (g, 1, width)
        inside = op.Less(d2, op.Gather(op.Constant(value_floats=_offset_table(r2)), op.Sub(qt, ct), axis=0))
    else:
        inside = op.Less(d2, op.CastLike(op.Constant(value_float=float(r2[0])), d2))
    inside = op.And(op.And(inside, op.Unsqueeze(real, _ints(1))), op.Unsqueeze(op.Cast(qreal, to=9), _ints(2)))
    inf = op.CastLike(op.Constant(value_float=float("inf")), d2)
    if nearest:
        key = op.Where(inside, d2, inf)
    else:  # the lowest indices: the candidates' positions
        key = op.Where(inside, op.CastLike(op.Unsqueeze(op.Unsqueeze(_arange(width), _ints(0)), _ints(0)), d2), inf)
    K = _ints(nsample)
    kk = op.Min(K, width)
    _, take = op.TopK(key, kk, axis=2, largest=0, sorted=1)  # (g, C, kk) candidate positions
    slot = op.Range(_scalar(0), _scalar(nsample), _scalar(1))
    take = op.GatherElements(take, op.Expand(op.Min(slot, op.Sub(kk, _ints(1))), op.Concat(shape, K, axis=0)),
                             axis=2)  # (g, C, K): columns past min(K, width) repeat
    got_count = op.Min(op.Cast(op.ReduceSum(op.Cast(inside, to=1), _ints(2), keepdims=0), to=7), K)  # (g, C)
    local = op.Sub(_pick(cand, take, width, gr.g), op.Unsqueeze(base, _ints(2)))  # (g, C, K) within the cloud
    first = op.Slice(local, _ints(0), _ints(1), _ints(2))
    pad = op.Where(op.Greater(op.Unsqueeze(got_count, _ints(2)), _ints(0)), first, op.Mul(first, _ints(0)))
    return op.Where(op.Less(slot, op.Unsqueeze(got_count, _ints(2))), local, pad), got_count


def block_ball_query(query, points, query_time, point_time, query_lengths, point_lengths, r2, scalar_radius: bool,
                     chained: bool, nsample: int, nearest: bool):
    """``query (B, M, Q, 3)``, ``points (B, N, 3)``, times ``(B, M)`` / ``(B, N)`` or None,
    lengths or None, ``r2`` the squared radii by ``|t' - t|`` (float32): the ball query's
    ``(idx, dists2, count)`` as the dense translation computes them."""
    qs = op.Shape(query)
    B, M, Q = (op.Slice(qs, _ints(k), _ints(k + 1)) for k in range(3))
    N = op.Shape(points, start=1, end=2)
    BM, BN = op.Concat(B, M, axis=0), op.Concat(B, N, axis=0)
    timed = point_time is not None and not scalar_radius
    rmax = float(np.sqrt(np.float64(max(r2))))
    blocks = _sort_blocks(op.Squeeze(op.Slice(query, _ints(0), _ints(1), _ints(2)), _ints(2)), B, M, 2 * rmax)
    three = _ints(3)
    Q3 = op.Mul(Q, three)
    qpos = op.Reshape(blocks.take(op.Reshape(query, op.Concat(B, M, Q3, axis=0)), B, [Q3]),
                      op.Concat(blocks.shape, Q, three, axis=0))  # (nb, C, Q, 3)
    qreal = blocks.take(op.Cast(_lengths_mask(M, query_lengths, BM), to=7), B)  # (nb, C)
    real_q = op.Reshape(op.Expand(op.Unsqueeze(qreal, _ints(2)), op.Concat(blocks.shape, Q, axis=0)),
                        op.Concat(blocks.nb, op.Mul(_ints(BLOCK), Q), _ints(1), axis=0))
    lo, hi = _box(op.Reshape(qpos, op.Concat(blocks.nb, op.Mul(_ints(BLOCK), Q), three, axis=0)),
                  op.Cast(real_q, to=9), rmax * (1 + 1e-5) + 1e-6)  # the slack: float rounding
    ckey, counts, BNf, base, flat_pts = _candidates(points, _lengths_mask(N, point_lengths, BN), lo, hi, blocks, B, N, 1)
    qt = _offsets_checked(blocks.take(query_time, B), query_time, point_time) if timed else None
    K = _ints(nsample)
    groups = _groups(ckey, counts, BNf, blocks.nb, 1)
    parts = [_ball_block_stage(gr, qpos, qreal, qt, base, flat_pts, point_time, r2, timed, chained, nsample, nearest)
             for gr in groups]
    got_idx = _scatter_groups(groups, [p[0] for p in parts], op.Concat(blocks.shape, K, axis=0))
    got_count = _scatter_groups(groups, [p[1] for p in parts], blocks.shape)
    idx, count = blocks.back(got_idx, B, M, [K]), blocks.back(got_count, B, M)
    # the distances of the picks (a count of 0 picks point 0, as the kernels), the same float operations
    flat_idx = op.Add(idx, op.Unsqueeze(op.Mul(op.Unsqueeze(_arange(B), _ints(1)), N), _ints(2)))  # (B, M, K)
    picked = op.Gather(flat_pts, flat_idx, axis=0)  # (B, M, K, 3)
    if chained:
        frame = op.Gather(op.Reshape(point_time, _ints(-1)), flat_idx, axis=0)  # (B, M, K)
        at = op.GatherElements(query, op.Expand(op.Unsqueeze(frame, _ints(3)), op.Concat(B, M, K, three, axis=0)), axis=2)
    else:
        at = query  # (B, M, 1, 3)
    px, py, pz = op.Split(picked, num_outputs=3, axis=3)
    ax, ay, az = op.Split(at, num_outputs=3, axis=3)
    return idx, op.Squeeze(_d2(px, py, pz, ax, ay, az), _ints(3)), count


def _knn_block_stage(gr: _Group, qpos, base, flat_pts, k: int):
    """One group's blocks: the k nearest candidates ``(g, C, k)`` within the cloud and their squared
    distances, as the dense search finds them."""
    cx, cy, cz = _coords_row(op.Gather(flat_pts, gr.cand, axis=0))
    qpos = op.Gather(qpos, gr.gid, axis=0)  # (g, C, 3)
    ax, ay, az = (op.Unsqueeze(c, _ints(2)) for c in (op.Squeeze(c, _ints(2)) for c in op.Split(qpos, num_outputs=3, axis=2)))
    d2 = _d2(cx, cy, cz, ax, ay, az)  # (g, C, width)
    d2 = op.Where(op.Unsqueeze(gr.real, _ints(1)), d2, op.CastLike(op.Constant(value_float=float("inf")), d2))
    vals, take = op.TopK(d2, _ints(k), axis=2, largest=0, sorted=1)
    return op.Sub(_pick(gr.cand, take, gr.width, gr.g), op.Unsqueeze(op.Gather(base, gr.gid, axis=0), _ints(2))), vals


def block_knn(query, points, query_lengths, point_lengths, k: int):
    """kNN ``(idx, dists2)`` of ``query (B, M, 3)`` among ``points (B, N, 3)`` as the dense
    translation computes them (ties by the lower index). Each block's box is grown by a margin of
    about twice the k-th neighbour's distance at the cloud's mean density; a centre whose k-th
    candidate is nearer than its box's nearest face has its k nearest points among the candidates
    (no point outside is as near); the others are searched densely (``NonZero`` of them, few)."""
    qs = op.Shape(query)
    B, M = op.Slice(qs, _ints(0), _ints(1)), op.Slice(qs, _ints(1), _ints(2))
    N = op.Shape(points, start=1, end=2)
    BM, BN = op.Concat(B, M, axis=0), op.Concat(B, N, axis=0)
    preal = _lengths_mask(N, point_lengths, BN)
    # the margin: 2 sqrt(k) x the mean spacing of the cloud's points, in the plane or in space, the larger
    lo_p = op.ReduceMin(points, _ints(1), keepdims=0)
    span = op.Add(op.Sub(op.ReduceMax(points, _ints(1), keepdims=0), lo_p), op.Constant(value_float=1e-3))  # (B, 3)
    n = op.Cast(op.Unsqueeze(op.Shape(points, start=1, end=2) if point_lengths is None else
                             op.Max(point_lengths, _ints(1)), _ints(-1)), to=1)
    sx, sy, _ = op.Split(span, num_outputs=3, axis=1)
    plane = op.Sqrt(op.Div(op.Mul(sx, sy), n))
    space = op.Pow(op.Div(op.ReduceProd(span, _ints(1), keepdims=1), n), op.Constant(value_float=1.0 / 3.0))
    margin_b = op.Mul(op.Max(plane, space), op.Constant(value_float=2.0 * float(np.sqrt(k))))  # (B, 1)
    blocks = _sort_blocks(query, B, M, 1e-6)
    qpos = blocks.take(query, B, [_ints(3)])  # (nb, C, 3)
    lo, hi = _box(qpos, None, op.Gather(margin_b, blocks.bid, axis=0))
    ckey, counts, BNf, base, flat_pts = _candidates(points, preal, lo, hi, blocks, B, N, k)
    groups = _groups(ckey, counts, BNf, blocks.nb, k)
    parts = [_knn_block_stage(gr, qpos, base, flat_pts, k) for gr in groups]
    shape = op.Concat(blocks.shape, _ints(k), axis=0)
    local, vals = (_scatter_groups(groups, [p[j] for p in parts], shape) for j in (0, 1))
    # certified: the k-th nearer than the box's nearest face (a relative slack for float rounding)
    gap = op.ReduceMin(op.Min(op.Sub(qpos, op.Unsqueeze(lo, _ints(1))), op.Sub(op.Unsqueeze(hi, _ints(1)), qpos)),
                       _ints(2), keepdims=0)  # (nb, C)
    kth = op.Squeeze(op.Slice(vals, _ints(k - 1), _ints(k), _ints(2)), _ints(2))
    ok = op.And(op.Greater(gap, op.Constant(value_float=0.0)),
                op.Less(op.Add(op.Mul(kth, op.Constant(value_float=1.0 + 1e-5)), op.Constant(value_float=1e-12)),
                        op.Mul(gap, gap)))
    idx = blocks.back(local, B, M, [_ints(k)])
    dist = blocks.back(vals, B, M, [_ints(k)])
    ok = op.Cast(blocks.back(op.Cast(ok, to=7), B, M), to=9)  # (B, M)
    # the rest densely: their rows (b, m), the cloud's points as (F, N) per coordinate
    rest = op.Transpose(op.NonZero(op.Not(ok)), perm=[1, 0])  # (F, 2)
    fb = op.Squeeze(op.Slice(rest, _ints(0), _ints(1), _ints(1)), _ints(1))  # (F,)
    fq = op.GatherND(query, rest)  # (F, 3)
    qx, qy, qz = (op.Unsqueeze(op.Squeeze(c, _ints(1)), _ints(1)) for c in op.Split(fq, num_outputs=3, axis=1))  # (F, 1)
    px, py, pz = (op.Gather(op.Squeeze(c, _ints(2)), fb, axis=0) for c in op.Split(points, num_outputs=3, axis=2))  # (F, N)
    fd2 = _d2(px, py, pz, qx, qy, qz)
    fd2 = op.Where(op.Gather(preal, fb, axis=0), fd2, op.CastLike(op.Constant(value_float=float("inf")), fd2))
    fv, fi = op.TopK(fd2, _ints(k), axis=1, largest=0, sorted=1)
    idx = op.ScatterND(idx, rest, fi)
    dist = op.ScatterND(dist, rest, fv)
    if query_lengths is not None:
        real_q = op.Unsqueeze(_lengths_mask(M, query_lengths, BM), _ints(2))
        idx = op.Where(real_q, idx, op.Mul(idx, _ints(0)))
    return idx, dist
