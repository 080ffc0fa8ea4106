"""Blocks for the ONNX graphs' searches and sampling: points (or centres) sorted by the (x, y) cell
they lie in and cut into blocks of consecutive ones (:func:`_sort_blocks`), each block's bounding
box (:func:`_box`), the points inside each box in the points' own order (:func:`_candidates`), and
the blocks in runs sorted by their candidate count, each padded to its own fullest block
(:func:`_groups`, :func:`_scatter_groups`). Used by :mod:`~meteornet.deploy.onnx_search` and
:mod:`~meteornet.deploy.onnx_fps`.
"""

from __future__ import annotations

from dataclasses import dataclass

from onnxscript import opset18 as op

from .onnx_graph import _arange, _ints, _scalar

#: centres per block: fewer, larger boxes against more padding (32 measured fastest of 16 / 32 / 64 at
#: 2,048 x 16,384; docs/deploy.md)
BLOCK = 32
#: runs of blocks sorted by their candidate count, each padded to its own fullest block: where each run
#: ends, in twentieths of the blocks (the first ten twentieths, five, three, two). On the benchmark
#: scene's first ball query (64 blocks) the padded work is 0.51 of one run's, 0.59 with three equal
#: runs, 0.49 with the best four cuts of that scene, 0.41 with no padding at all
GROUP_ENDS = (10, 15, 18, 20)


def _lengths_mask(n, lengths, BN):
    """(B, n) bool: True below ``lengths (B,)`` (all True for None)."""
    if lengths is None:
        return op.Cast(op.Expand(_ints(1), BN), to=9)
    return op.Less(op.Unsqueeze(_arange(n), _ints(0)), op.Unsqueeze(lengths, _ints(1)))


@dataclass
class _Blocks:
    order: object  # (B, M) the centres in sorted order
    ordp: object  # (B, Mp) the same, the last repeated up to a whole number of blocks
    nb: object  # (1,) blocks in all, nb_per of them per cloud
    nb_per: object
    Mp: object
    bid: object  # (nb,) each block's cloud
    shape: object  # (2,) = (nb, BLOCK)

    def take(self, x, B, tail=()):
        """``(B, M, *tail)`` -> ``(nb, BLOCK, *tail)`` in sorted order."""
        if tail:
            g = op.Reshape(self.ordp, op.Concat(B, self.Mp, op.Constant(value_ints=[1] * len(tail)), axis=0))
            got = op.GatherElements(x, op.Expand(g, op.Concat(B, self.Mp, *tail, axis=0)), axis=1)
        else:
            got = op.GatherElements(x, self.ordp, axis=1)
        return op.Reshape(got, op.Concat(self.shape, *tail, axis=0))

    def back(self, x, B, M, tail=()):
        """``(nb, BLOCK, *tail)`` -> ``(B, M, *tail)`` in the centres' order: the inverse of the
        sort (the repeated last centres are dropped)."""
        BM = op.Concat(B, M, axis=0)
        inv = op.ScatterElements(op.Expand(_ints(0), BM), self.order, op.Expand(op.Unsqueeze(_arange(M), _ints(0)), BM),
                                 axis=1)
        x = op.Reshape(x, op.Concat(B, self.Mp, *tail, axis=0))
        if not tail:
            return op.GatherElements(x, inv, axis=1)
        g = op.Reshape(inv, op.Concat(B, M, op.Constant(value_ints=[1] * len(tail)), axis=0))
        return op.GatherElements(x, op.Expand(g, op.Concat(B, M, *tail, axis=0)), axis=1)


def _sort_blocks(centre, B, M, min_side: float, size: int = BLOCK) -> _Blocks:
    """Sort the centres ``(B, M, 3)`` by the (x, y) cell they lie in, of a side that holds about
    ``size`` centres (at least ``min_side``), columns in serpentine order, and cut them into blocks of
    ``size``: a block is about one cell."""
    xy = op.Slice(centre, _ints(0), _ints(2), _ints(2))  # (B, M, 2)
    origin = op.ReduceMin(xy, _ints(1), keepdims=1)
    span = op.Sub(op.ReduceMax(xy, _ints(1), keepdims=1), origin)  # (B, 1, 2)
    area = op.ReduceProd(op.Add(span, op.Constant(value_float=min_side)), _ints(2), keepdims=1)  # (B, 1, 1)
    per = op.Div(op.Cast(_ints(size), to=1), op.Cast(M, to=1))
    side = op.Max(op.Sqrt(op.Mul(area, per)), op.Constant(value_float=min_side))
    cell = op.Clip(op.Floor(op.Div(op.Sub(xy, origin), side)), op.Constant(value_float=0.0),
                   op.Constant(value_float=4095.0))
    cx, cy = op.Split(op.Cast(cell, to=7), num_outputs=2, axis=2)
    cy = op.Where(op.Equal(op.Mod(cx, _ints(2)), _ints(0)), cy, op.Sub(_ints(4095), cy))  # serpentine
    key = op.Squeeze(op.Add(op.Mul(cx, _ints(4096)), cy), _ints(2))  # (B, M)
    _, order = op.TopK(key, M, axis=1, largest=0, sorted=1)
    nb_per = op.Div(op.Add(M, _ints(size - 1)), _ints(size))  # blocks per cloud
    Mp = op.Mul(nb_per, _ints(size))
    j = op.Min(op.Unsqueeze(_arange(Mp), _ints(0)), op.Sub(M, _ints(1)))
    ordp = op.GatherElements(order, op.Expand(j, op.Concat(B, Mp, axis=0)), axis=1)  # (B, Mp): the last repeats
    nb = op.Mul(B, nb_per)
    bid = op.Div(_arange(nb), op.Squeeze(nb_per, _ints(0)))
    return _Blocks(order, ordp, nb, nb_per, Mp, bid, op.Concat(nb, _ints(size), axis=0))


def _box(positions, real, margin):
    """The blocks' bounding boxes ``lo, hi (nb, 3)`` of ``positions (nb, P, 3)`` where ``real (nb, P,
    1)`` (None: all of them), grown by ``margin`` (a float, or an ``(nb, 1)`` tensor)."""
    if real is None:
        lo, hi = op.ReduceMin(positions, _ints(1), keepdims=0), op.ReduceMax(positions, _ints(1), keepdims=0)
    else:
        big = op.CastLike(op.Constant(value_float=float("inf")), positions)
        lo = op.ReduceMin(op.Where(real, positions, big), _ints(1), keepdims=0)
        hi = op.ReduceMax(op.Where(real, positions, op.Neg(big)), _ints(1), keepdims=0)
    if isinstance(margin, float):
        margin = op.CastLike(op.Constant(value_float=margin), lo)
    return op.Sub(lo, margin), op.Add(hi, margin)


def _candidates(points, preal, lo, hi, blocks: _Blocks, B, N, extra: int):
    """The points inside each block's box, in the points' order (the dense search's ties), as keys
    for :func:`_groups`: ``ckey (nb, X + extra)`` the rows of the flat ``(B * N, 3)`` points inside
    the box and ``B * N`` (past the end) elsewhere, with ``extra`` past-the-end columns; ``counts
    (nb,)`` the points inside each box; then ``B * N`` (1,), each block's first flat row ``(nb, 1)``
    and the flat points. A strip of each cloud's x order (lo_x <= x <= hi_x, found by counting),
    then y and z."""
    BN = op.Concat(B, N, axis=0)
    px = op.Squeeze(op.Slice(points, _ints(0), _ints(1), _ints(2)), _ints(2))  # (B, N)
    px = op.Where(preal, px, op.Expand(op.CastLike(op.Constant(value_float=float("inf")), px), BN))  # past a length: in no box
    xsorted, xo = op.TopK(px, N, axis=1, largest=0, sorted=1)
    xorder = op.Reshape(op.Add(xo, op.Mul(op.Unsqueeze(_arange(B), _ints(1)), N)), _ints(-1))  # flat rows in x order
    flat_pts = op.Reshape(points, _ints(-1, 3))
    BNf = op.Shape(xorder)
    lx, ly, lz = op.Split(lo, num_outputs=3, axis=1)  # (nb, 1)
    hx, hy, hz = op.Split(hi, num_outputs=3, axis=1)
    xs_b = op.Gather(xsorted, blocks.bid, axis=0)  # (nb, N)
    # (counts summed in float32, exact below 2^24 points, faster than int64 in ONNX Runtime)
    start = op.Cast(op.ReduceSum(op.Cast(op.Less(xs_b, lx), to=1), _ints(1), keepdims=1), to=7)  # (nb, 1)
    length = op.Sub(op.Cast(op.ReduceSum(op.Cast(op.LessOrEqual(xs_b, hx), to=1), _ints(1), keepdims=1), to=7), start)
    X = op.Max(op.ReduceMax(length, keepdims=0), _scalar(1))
    ar = op.Unsqueeze(op.Range(_scalar(0), X, _scalar(1)), _ints(0))  # (1, X)
    base = op.Unsqueeze(op.Mul(blocks.bid, op.Squeeze(N, _ints(0))), _ints(1))  # (nb, 1) the block's first flat row
    strip = op.Gather(xorder, op.Min(op.Add(op.Add(base, start), ar), op.Sub(BNf, _ints(1))), axis=0)  # (nb, X)
    _, sy, sz = op.Split(op.Gather(flat_pts, strip, axis=0), num_outputs=3, axis=2)
    sy, sz = op.Squeeze(sy, _ints(2)), op.Squeeze(sz, _ints(2))
    inbox = op.And(op.Less(ar, length), op.And(op.And(op.GreaterOrEqual(sy, ly), op.LessOrEqual(sy, hy)),
                                               op.And(op.GreaterOrEqual(sz, lz), op.LessOrEqual(sz, hz))))
    counts = op.Cast(op.ReduceSum(op.Cast(inbox, to=1), _ints(1), keepdims=0), to=7)  # (nb,)
    past = op.Expand(BNf, op.Concat(blocks.nb, _ints(extra), axis=0))
    ckey = op.Concat(op.Where(inbox, strip, op.Expand(BNf, op.Shape(strip))), past, axis=1)  # (nb, X + extra)
    return ckey, counts, BNf, base, flat_pts


@dataclass
class _Group:
    gid: object  # (g,) its blocks
    g: object  # (1,) how many
    cand: object  # (g, width) rows of the flat points (clamped to a real row)
    real: object  # (g, width) bool
    width: object  # (1,)


def _groups(ckey, counts, BNf, nb, extra: int) -> list[_Group]:
    """The blocks sorted by their candidate count and cut into runs (:data:`GROUP_ENDS`), each padded
    to its own fullest block's count (+ ``extra``) instead of all to the fullest of all; a run that
    would be empty (fewer blocks than runs) takes the last block again (its results are the same)."""
    vals, perm = op.TopK(counts, op.Reshape(nb, _ints(1)), axis=0, largest=0, sorted=1)
    n = op.Squeeze(nb, _ints(0))
    out, lo = [], _scalar(0)
    for end in GROUP_ENDS:
        lo = op.Min(lo, op.Sub(n, _scalar(1)))
        hi = op.Max(op.Div(op.Mul(n, _scalar(end)), _scalar(GROUP_ENDS[-1])), op.Add(lo, _scalar(1)))
        lo1, hi1 = op.Unsqueeze(lo, _ints(0)), op.Unsqueeze(hi, _ints(0))
        gid = op.Slice(perm, lo1, hi1, _ints(0))
        width = op.Add(op.Slice(vals, op.Sub(hi1, _ints(1)), hi1, _ints(0)), _ints(extra))  # its fullest + extra
        cand, _ = op.TopK(op.Gather(ckey, gid, axis=0), width, axis=1, largest=0, sorted=1)  # (g, width)
        out.append(_Group(gid, op.Sub(hi1, lo1), op.Min(cand, op.Sub(BNf, _ints(1))), op.Less(cand, BNf), width))
        lo = hi
    return out


def _scatter_groups(groups: list[_Group], parts: list, nb_shape):
    """The groups' results ``(g, ...)`` back in block order ``(nb, ...)`` (a block taken twice
    writes the same values twice)."""
    gid = op.Unsqueeze(op.Concat(*(gr.gid for gr in groups), axis=0), _ints(1))
    got = op.Concat(*parts, axis=0)
    zeros = op.Expand(op.CastLike(op.Constant(value_int=0), got), nb_shape)
    return op.ScatterND(zeros, gid, got)
