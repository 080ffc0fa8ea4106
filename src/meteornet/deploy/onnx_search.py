"""The ball query in standard ONNX operators, touching only each block of centres' candidates.

A dense search computes every centre x point distance (``(B, M, N)``: 33.5 M pairs at 2,048 x
16,384) where a centre's neighbours are a few per cent of the points. Here the centres are sorted
by the grid cell (of side twice the largest radius) they lie in, cut into blocks of :data:`BLOCK`
consecutive centres, and an ONNX ``Loop`` runs one block per step: the points inside the block's
bounding box grown by the largest radius (one comparison per point, ``NonZero``, in index order),
then the block x candidates distances, the radius test and ``TopK`` exactly as the dense search
does them. Every point within a radius of a centre lies in its block's box, the candidates keep
the points' order, and the distances are the same float operations on the same values: the
indices (ties included), counts and distances equal the dense search's, whatever order the sort
gives (it decides only how small the boxes are). The blocks' results are put back in the
centres' order by the inverse of the sort.
"""

from __future__ import annotations

import numpy as np
from onnxscript import opset18 as op

#: centres per Loop step: fewer steps against smaller boxes (measured: benchmarks/profile_onnx.py)
BLOCK = 64


def _ints(*v: int):
    return op.Constant(value_ints=list(v))


def _scalar(v: int):
    return op.Constant(value_int=v)


def block_ball_query(query, points, query_time, point_time, query_lengths, point_lengths, r2, scalar_radius: bool,
                     chained: bool, nsample: int, nearest: bool):
    """``query (B, M, Q, 3)``, ``points (B, N, 3)``, times ``(B, M)`` / ``(B, N)`` or None,
    lengths or None, ``r2`` the squared radii by ``|t' - t|`` (float32): the ball query's
    ``(idx, dists2, count)`` as the dense translation computes them."""
    qs = op.Shape(query)
    B, M, Q = (op.Slice(qs, _ints(k), _ints(k + 1)) for k in range(3))
    N = op.Shape(points, start=1, end=2)
    BM, BN = op.Concat(B, M, axis=0), op.Concat(B, N, axis=0)
    zero_bm, zero_bn = op.Expand(_ints(0), BM), op.Expand(_ints(0), BN)
    timed = point_time is not None and not scalar_radius
    qtime = query_time if timed else zero_bm
    ptime = point_time if timed else zero_bn
    pframe = point_time if chained else zero_bn
    qreal = (op.Expand(op.Constant(value_ints=[1]), BM) if query_lengths is None else
             op.Cast(op.Less(op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(M, _ints(0)), _scalar(1)), _ints(0)),
                             op.Unsqueeze(query_lengths, _ints(1))), to=7))
    preal = (op.Expand(op.Constant(value_ints=[1]), BN) if point_lengths is None else
             op.Cast(op.Less(op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(N, _ints(0)), _scalar(1)), _ints(0)),
                             op.Unsqueeze(point_lengths, _ints(1))), to=7))
    rmax = float(np.sqrt(np.float64(max(r2))))
    margin = rmax * (1 + 1e-5) + 1e-6  # the box's slack over the largest radius (float rounding)
    # sort the centres by the (x, y) cell of their first position, of a side that holds about BLOCK
    # centres (at least 2 * rmax), columns in serpentine order: a block is about one cell
    centre = op.Squeeze(op.Slice(query, _ints(0), _ints(1), _ints(2)), _ints(2))  # (B, M, 3)
    xy = op.Slice(centre, _ints(0), _ints(2), _ints(2))  # (B, M, 2)
    origin = op.ReduceMin(xy, _ints(1), keepdims=1)
    span = op.Sub(op.ReduceMax(xy, _ints(1), keepdims=1), origin)  # (B, 1, 2)
    area = op.ReduceProd(op.Add(span, op.Constant(value_float=2 * rmax)), _ints(2), keepdims=1)  # (B, 1, 1)
    per = op.Div(op.Cast(_ints(BLOCK), to=1), op.Cast(M, to=1))
    side = op.Max(op.Sqrt(op.Mul(area, per)), op.Constant(value_float=2 * rmax))
    cell = op.Clip(op.Floor(op.Div(op.Sub(xy, origin), side)), op.Constant(value_float=0.0),
                   op.Constant(value_float=4095.0))
    cx, cy = op.Split(op.Cast(cell, to=7), num_outputs=2, axis=2)
    cy = op.Where(op.Equal(op.Mod(cx, _ints(2)), _ints(0)), cy, op.Sub(_ints(4095), cy))  # serpentine
    key = op.Squeeze(op.Add(op.Mul(cx, _ints(4096)), cy), _ints(2))  # (B, M)
    _, order = op.TopK(key, M, axis=1, largest=0, sorted=1)
    nb_per = op.Div(op.Add(M, _ints(BLOCK - 1)), _ints(BLOCK))  # blocks per cloud
    Mp = op.Mul(nb_per, _ints(BLOCK))
    j = op.Min(op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(Mp, _ints(0)), _scalar(1)), _ints(0)),
               op.Sub(M, _ints(1)))
    ordp = op.GatherElements(order, op.Expand(j, op.Concat(B, Mp, axis=0)), axis=1)  # (B, Mp): the last repeats
    nb = op.Mul(B, nb_per)
    blocks = op.Concat(nb, _ints(BLOCK), axis=0)

    def per_block(x, tail):  # (B, M, *tail) -> (nb, BLOCK, *tail) in sorted order
        g = op.Reshape(ordp, op.Concat(B, Mp, op.Constant(value_ints=[1] * len(tail)), axis=0))
        got = op.GatherElements(x, op.Expand(g, op.Concat(B, Mp, *tail, axis=0)), axis=1) if tail else \
            op.GatherElements(x, ordp, axis=1)
        return op.Reshape(got, op.Concat(blocks, *tail, axis=0))

    three = _ints(3)
    qpos = op.Reshape(per_block(op.Reshape(query, op.Concat(B, M, op.Mul(Q, three), axis=0)), [op.Mul(Q, three)]),
                      op.Concat(blocks, Q, three, axis=0))
    flat = op.Reshape(qpos, op.Concat(nb, op.Mul(_ints(BLOCK), Q), three, axis=0))
    real_b = op.Reshape(op.Expand(op.Reshape(per_block(qreal, []), op.Concat(blocks, _ints(1), axis=0)),
                                  op.Concat(blocks, Q, axis=0)), op.Concat(nb, op.Mul(_ints(BLOCK), Q), _ints(1), axis=0))
    big = op.CastLike(op.Constant(value_float=float("inf")), flat)
    lo = op.ReduceMin(op.Where(op.Cast(real_b, to=9), flat, big), _ints(1), keepdims=0)
    hi = op.ReduceMax(op.Where(op.Cast(real_b, to=9), flat, op.Neg(big)), _ints(1), keepdims=0)
    lo = op.Sub(lo, op.CastLike(op.Constant(value_float=margin), lo))
    hi = op.Add(hi, op.CastLike(op.Constant(value_float=margin), hi))
    bid = op.Div(op.Range(_scalar(0), op.Squeeze(nb, _ints(0)), _scalar(1)), op.Squeeze(nb_per, _ints(0)))
    table = op.Constant(value_floats=[*map(float, r2), float("-inf")])
    # every cloud's x in ascending order, the points past its length last (+inf: in no box)
    px = op.Squeeze(op.Slice(points, _ints(0), _ints(1), _ints(2)), _ints(2))  # (B, N)
    px = op.Where(op.Cast(preal, to=9), px, op.Expand(big, BN))
    xsorted, xo = op.TopK(px, N, axis=1, largest=0, sorted=1)
    rows = op.Mul(op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(B, _ints(0)), _scalar(1)), _ints(1)), N)  # (B, 1)
    xorder = op.Reshape(op.Add(xo, rows), _ints(-1))  # rows of the flat points, in each cloud's x order
    flat_pts = op.Reshape(points, _ints(-1, 3))
    BNf = op.Shape(xorder)
    # each block's strip of the x order: lo_x <= x <= hi_x, padded to the longest strip
    lx, ly, lz = op.Split(lo, num_outputs=3, axis=1)  # (nb, 1)
    hx, hy, hz = op.Split(hi, num_outputs=3, axis=1)
    xs_b = op.Gather(xsorted, bid, axis=0)  # (nb, N)
    # (counts summed in float32, exact below 2^24 points, faster than int64 in ONNX Runtime)
    start = op.Cast(op.ReduceSum(op.Cast(op.Less(xs_b, lx), to=1), _ints(1), keepdims=1), to=7)  # (nb, 1)
    length = op.Sub(op.Cast(op.ReduceSum(op.Cast(op.LessOrEqual(xs_b, hx), to=1), _ints(1), keepdims=1), to=7), start)
    X = op.Max(op.ReduceMax(length, keepdims=0), _scalar(1))
    ar = op.Unsqueeze(op.Range(_scalar(0), X, _scalar(1)), _ints(0))  # (1, X)
    in_strip = op.Less(ar, length)  # (nb, X)
    base = op.Unsqueeze(op.Mul(bid, op.Squeeze(N, _ints(0))), _ints(1))  # (nb, 1) the block's first flat row
    spos = op.Min(op.Add(op.Add(base, start), ar), op.Sub(BNf, _ints(1)))
    strip = op.Gather(xorder, spos, axis=0)  # (nb, X) flat rows
    sp = op.Gather(flat_pts, strip, axis=0)  # (nb, X, 3)
    _, sy, sz = op.Split(sp, num_outputs=3, axis=2)
    sy, sz = op.Squeeze(sy, _ints(2)), op.Squeeze(sz, _ints(2))
    inbox = op.And(in_strip, op.And(op.And(op.GreaterOrEqual(sy, ly), op.LessOrEqual(sy, hy)),
                                    op.And(op.GreaterOrEqual(sz, lz), op.LessOrEqual(sz, hz))))
    # the candidates in the points' order (the dense search's ties), padded with past-the-end rows
    S1 = op.Add(op.Cast(op.ReduceMax(op.ReduceSum(op.Cast(inbox, to=1), _ints(1), keepdims=0), keepdims=1), to=7), _ints(1))
    past = op.Expand(BNf, op.Concat(nb, _ints(1), axis=0))
    ckey = op.Concat(op.Where(inbox, strip, op.Expand(BNf, op.Shape(strip))), past, axis=1)  # (nb, X + 1)
    cand, _ = op.TopK(ckey, S1, axis=1, largest=0, sorted=1)  # (nb, S + 1)
    real = op.Less(cand, BNf)
    cand = op.Min(cand, op.Sub(BNf, _ints(1)))
    cp = op.Gather(flat_pts, cand, axis=0)  # (nb, S + 1, 3)
    cx, cy, cz = (op.Unsqueeze(op.Squeeze(c, _ints(2)), _ints(1)) for c in op.Split(cp, num_outputs=3, axis=2))  # (nb, 1, S + 1)
    qb = qpos  # (nb, C, Q, 3)
    if chained:  # the centre's position in each candidate's frame
        fr = op.Gather(op.Reshape(pframe, _ints(-1)), cand, axis=0)  # (nb, S + 1)
        shape = op.Concat(blocks, op.Shape(cand, start=1, end=2), three, axis=0)
        at = op.GatherElements(qb, op.Expand(op.Unsqueeze(op.Unsqueeze(fr, _ints(1)), _ints(3)), shape), axis=2)
    else:
        at = op.Slice(qb, _ints(0), _ints(1), _ints(2))  # (nb, C, 1, 3)
    ax, ay, az = (op.Squeeze(c, _ints(3)) for c in op.Split(at, num_outputs=3, axis=3))
    dx, dy, dz = op.Sub(cx, ax), op.Sub(cy, ay), op.Sub(cz, az)
    d2 = op.Add(op.Add(op.Mul(dx, dx), op.Mul(dy, dy)), op.Mul(dz, dz))  # (nb, C, S + 1)
    if timed:
        ct = op.Unsqueeze(op.Gather(op.Reshape(ptime, _ints(-1)), cand, axis=0), _ints(1))  # (nb, 1, S + 1)
        dt = op.Min(op.Abs(op.Sub(op.Unsqueeze(per_block(qtime, []), _ints(2)), ct)), _ints(len(r2)))
        inside = op.Less(d2, op.Gather(table, dt))
    else:
        inside = op.Less(d2, op.CastLike(op.Constant(value_float=float(r2[0])), d2))
    inside = op.And(op.And(inside, op.Unsqueeze(real, _ints(1))),
                    op.Unsqueeze(op.Cast(per_block(qreal, []), to=9), _ints(2)))
    inf = op.CastLike(op.Constant(value_float=float("inf")), d2)
    if nearest:
        key = op.Where(inside, d2, inf)
    else:
        pos = op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(S1, _ints(0)), _scalar(1)), _ints(0))
        key = op.Where(inside, op.CastLike(op.Unsqueeze(pos, _ints(0)), d2), inf)
    K = _ints(nsample)
    kk = op.Min(K, S1)
    _, take = op.TopK(key, kk, axis=2, largest=0, sorted=1)  # (nb, C, kk) candidate positions
    slot = op.Range(_scalar(0), _scalar(nsample), _scalar(1))
    take = op.GatherElements(take, op.Expand(op.Min(slot, op.Sub(kk, _ints(1))), op.Concat(blocks, K, axis=0)), axis=2)
    got_count = op.Min(op.Cast(op.ReduceSum(op.Cast(inside, to=1), _ints(2), keepdims=0), to=7), K)  # (nb, C)
    row0 = op.Unsqueeze(op.Mul(op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(nb, _ints(0)), _scalar(1)), _ints(1)), S1),
                        _ints(2))  # (nb, 1, 1): the block's first place in the flat candidates
    local = op.Sub(op.Gather(op.Reshape(cand, _ints(-1)), op.Add(take, row0), axis=0),
                   op.Unsqueeze(base, _ints(2)))  # (nb, C, K) indices within the cloud
    first = op.Slice(local, _ints(0), _ints(1), _ints(2))
    pad = op.Where(op.Greater(op.Unsqueeze(got_count, _ints(2)), _ints(0)), first, op.Mul(first, _ints(0)))
    got_idx = op.Where(op.Less(slot, op.Unsqueeze(got_count, _ints(2))), local, pad)
    # back to the centres' order: the inverse of the sort (the repeated last centres are dropped)
    inv = op.ScatterElements(op.Expand(_ints(0), BM), order,
                             op.Expand(op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(M, _ints(0)), _scalar(1)), _ints(0)), BM),
                             axis=1)
    idx_b = op.Reshape(got_idx, op.Concat(B, Mp, _ints(nsample), axis=0))
    idx = op.GatherElements(idx_b, op.Expand(op.Unsqueeze(inv, _ints(2)), op.Concat(B, M, _ints(nsample), axis=0)), axis=1)
    count = op.GatherElements(op.Reshape(got_count, op.Concat(B, Mp, axis=0)), inv, axis=1)
    # the distances of the picks, the same float operations as the loop's
    K = _ints(nsample)
    flat_idx = op.Add(idx, op.Unsqueeze(op.Mul(op.Unsqueeze(op.Range(_scalar(0), op.Squeeze(B, _ints(0)), _scalar(1)),
                                                            _ints(1)), N), _ints(2)))  # (B, M, K) rows of (B * N)
    picked = op.Gather(op.Reshape(points, _ints(-1, 3)), flat_idx, axis=0)  # (B, M, K, 3)
    frame = op.Gather(op.Reshape(pframe, _ints(-1)), flat_idx, axis=0)  # (B, M, K)
    at = op.GatherElements(query, op.Expand(op.Unsqueeze(frame, _ints(3)), op.Concat(B, M, K, three, axis=0)), axis=2)
    px, py, pz = op.Split(picked, num_outputs=3, axis=3)
    ax, ay, az = op.Split(at, num_outputs=3, axis=3)
    dx, dy, dz = op.Sub(px, ax), op.Sub(py, ay), op.Sub(pz, az)
    d2 = op.Squeeze(op.Add(op.Add(op.Mul(dx, dx), op.Mul(dy, dy)), op.Mul(dz, dz)), _ints(3))
    return idx, d2, count
