"""Farthest point sampling's loop in standard ONNX operators: one pick per ``Loop`` step.

Two loops give the same picks (ties by the lower index, as ``ArgMax`` and the kernels):

* the whole-cloud loop (:func:`_fps_loops`, ``large`` False), every point every step:
  ``GatherElements`` of the last pick, the squared distances summed x, y, z (the kernels' float
  operations), ``Min`` into the running distances, ``ArgMax``. Fourteen nodes a step, each over all N points: about 60 us a step at
  16,384 points and 110 us at 32,768 in ONNX Runtime on two cores.
* the block loop (``large`` True), for large clouds: the points sorted into blocks of
  :data:`FPS_BLOCK` by their (x, y) cell; each step updates only the blocks whose bounding box lies nearer the last
  pick than the block's largest running distance (``NonZero`` of them, ``GatherND``, ``ScatterND``).
  A skipped block loses nothing: its box's distance is computed with the same float operations on
  values no farther than any of its points' (rounding is monotonic), so no point's distance there
  is below the block's largest running distance. Each block keeps its largest running distance and
  the lowest index that holds it, and the pick is the lowest index among the blocks that hold the
  largest: the whole loop's pick, ties included. About forty nodes a step over small tensors: a
  fixed cost that pays from about :data:`FPS_BLOCKS_FROM` points.

Both loops sit in one script function, the branches of an ``If`` (a branch cannot call another
script function: the exporter leaves such a call as a function of its own, which ONNX Runtime cannot
load). The loops carry at most four values: onnxscript 0.7 orders the outputs of a ``Loop`` of five or
more carried values by a set's iteration order, which can differ from its body's (the hash seed
decides), and the graph then reads one value for another; ``tests/deploy`` checks the order under
several hash seeds.
"""

from __future__ import annotations

import onnxscript
from onnxscript import BOOL, FLOAT, INT64
from onnxscript import opset18 as op

from .onnx_blocks import _sort_blocks
from .onnx_graph import _ints

#: points per block of the block loop
FPS_BLOCK = 64
#: clouds of at least this many points (per cloud, padding included) take the block loop: 2,048 picks
#: side by side on the benchmark scene, idle, block / whole-cloud loop's time: 1.46 at 8,192 points,
#: 1.12 at 12,288, 0.90 at 16,384, 0.61 at 32,768 (docs/deploy.md)
FPS_BLOCKS_FROM = 14336


@onnxscript.script()
def _fps_loops(large: BOOL, px: FLOAT[...], py: FLOAT[...], pz: FLOAT[...], mind0: FLOAT[...], start: INT64[...],
               steps: INT64, bx: FLOAT[...], by: FLOAT[...], bz: FLOAT[...], bidx: INT64[...], bmind: FLOAT[...],
               lox: FLOAT[...], hix: FLOAT[...], loy: FLOAT[...], hiy: FLOAT[...], loz: FLOAT[...],
               hiz: FLOAT[...]) -> INT64[...]:
    """``px, py, pz (B, N)`` the cloud, ``mind0`` +inf for a point and -inf past a cloud's length,
    ``start (B, 1)``; for the block loop (``large``), ``b* (B, NB, S)`` the points in blocks
    (``bidx``: each slot's index in the cloud, ``bmind`` its ``mind0``) and ``lo*, hi* (B, NB)`` the
    blocks' boxes over their points (not read by the whole-cloud loop). Returns ``(B, steps + 1)``
    indices."""
    if large:
        zero = op.Constant(value_float=0.0)
        big = op.Constant(value_int=9223372036854775807)
        a0 = op.Constant(value_ints=[0])
        a1 = op.Constant(value_ints=[1])
        a2 = op.Constant(value_ints=[2])
        last = op.Constant(value_ints=[-1])
        end = op.Constant(value_ints=[9223372036854775807])
        mind = bmind
        bmax = op.ReduceMax(bmind, a2, keepdims=0)  # (B, NB) each block's largest running distance
        bfirst = op.ReduceMin(op.Where(op.Equal(bmind, op.Unsqueeze(bmax, a2)), bidx, big), a2, keepdims=0)  # its lowest index
        out = start
        for i in range(steps):
            cur = op.Slice(out, last, end, a1)  # (B, 1) the last pick
            cx = op.GatherElements(px, cur, axis=1)
            cy = op.GatherElements(py, cur, axis=1)
            cz = op.GatherElements(pz, cur, axis=1)
            gx = op.Max(op.Max(op.Sub(lox, cx), op.Sub(cx, hix)), zero)
            gy = op.Max(op.Max(op.Sub(loy, cy), op.Sub(cy, hiy)), zero)
            gz = op.Max(op.Max(op.Sub(loz, cz), op.Sub(cz, hiz)), zero)
            near = op.Less(op.Add(op.Add(op.Mul(gx, gx), op.Mul(gy, gy)), op.Mul(gz, gz)), bmax)
            idx = op.Transpose(op.NonZero(near), perm=[1, 0])  # (A, 2) the blocks to update: (cloud, block)
            rb = op.Slice(idx, a0, a1, a1)  # (A, 1)
            dx = op.Sub(op.GatherND(bx, idx), op.GatherND(cx, rb))  # (A, S)
            dy = op.Sub(op.GatherND(by, idx), op.GatherND(cy, rb))
            dz = op.Sub(op.GatherND(bz, idx), op.GatherND(cz, rb))
            new = op.Min(op.GatherND(mind, idx), op.Add(op.Add(op.Mul(dx, dx), op.Mul(dy, dy)), op.Mul(dz, dz)))
            mind = op.ScatterND(mind, idx, new)
            nmax = op.ReduceMax(new, a1, keepdims=1)  # (A, 1)
            bmax = op.ScatterND(bmax, idx, op.Squeeze(nmax, a1))
            bfirst = op.ScatterND(bfirst, idx, op.ReduceMin(op.Where(op.Equal(new, nmax), op.GatherND(bidx, idx), big),
                                                            a1, keepdims=0))
            top = op.ReduceMax(bmax, a1, keepdims=1)  # (B, 1)
            out = op.Concat(out, op.ReduceMin(op.Where(op.Equal(bmax, top), bfirst, big), a1, keepdims=1), axis=1)
        res = op.Identity(out)
    else:
        cur = start
        dist = mind0
        got = start
        for j in range(steps):
            ex = op.Sub(px, op.GatherElements(px, cur, axis=1))
            ey = op.Sub(py, op.GatherElements(py, cur, axis=1))
            ez = op.Sub(pz, op.GatherElements(pz, cur, axis=1))
            dist = op.Min(dist, op.Add(op.Add(op.Mul(ex, ex), op.Mul(ey, ey)), op.Mul(ez, ez)))
            cur = op.ArgMax(dist, axis=1, keepdims=1)
            got = op.Concat(got, cur, axis=1)
        res = op.Identity(got)
    return res


def _blocks(px, py, pz, mind0, B, N):
    """The block loop's inputs after the cloud ``(B, N)``: the points sorted into blocks by their
    (x, y) cell (the last block of a cloud padded with its last point again: the same point twice,
    in one block, updated alike)."""
    xyz = op.Concat(*(op.Unsqueeze(c, _ints(2)) for c in (px, py, pz)), axis=2)
    blocks = _sort_blocks(xyz, B, N, 1e-6, size=FPS_BLOCK)
    shape = op.Concat(B, blocks.nb_per, _ints(FPS_BLOCK), axis=0)
    bx, by, bz, bmind = (op.Reshape(op.GatherElements(c, blocks.ordp, axis=1), shape) for c in (px, py, pz, mind0))
    real = op.Greater(bmind, op.CastLike(op.Constant(value_float=float("-inf")), bmind))
    inf = op.CastLike(op.Constant(value_float=float("inf")), bx)
    boxes = []
    for c in (bx, by, bz):
        boxes += [op.ReduceMin(op.Where(real, c, inf), _ints(2), keepdims=0),
                  op.ReduceMax(op.Where(real, c, op.Neg(inf)), _ints(2), keepdims=0)]
    return bx, by, bz, op.Reshape(blocks.ordp, shape), bmind, boxes


def fps_loop(px, py, pz, mind0, start, steps, B, N, static_n: int | None):
    """The picks ``(B, steps + 1)`` of the cloud ``px, py, pz (B, N)`` from ``start (B, 1)``
    (``mind0``: +inf for a point, -inf past a cloud's length): the whole-cloud loop for clouds of
    fewer than :data:`FPS_BLOCKS_FROM` points, the block loop for larger ones; where the graph's N
    is not fixed (``static_n`` None), the ``If`` chooses at run time (the blocks are made either
    way: a sort of the cloud, a few milliseconds)."""
    if static_n is not None and static_n < FPS_BLOCKS_FROM:
        no = op.Constant(value_int=0)
        return _fps_loops(op.Cast(no, to=9), px, py, pz, mind0, start, steps, *[px] * 3, start, *[px] * 7)
    bx, by, bz, bidx, bmind, boxes = _blocks(px, py, pz, mind0, B, N)
    large = op.GreaterOrEqual(op.Squeeze(N, _ints(0)), op.Constant(value_int=FPS_BLOCKS_FROM))
    return _fps_loops(large, px, py, pz, mind0, start, steps, bx, by, bz, bidx, bmind, *boxes)
