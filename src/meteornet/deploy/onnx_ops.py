"""The registered ops (``torch.ops.meteornet.*``) in standard ONNX operators, for
``torch.onnx.export(..., custom_translation_table=ONNX_TRANSLATIONS)``.

Each translation computes what the op's kernels compute, in the same float order, so that
stock ONNX Runtime gives the same sampled indices and the same distances bit for bit:

* farthest point sampling: an ONNX ``Loop`` of ``npoint - 1`` steps (:mod:`~meteornet.deploy.onnx_fps`:
  the whole cloud each step, or for large clouds only the blocks of points the last pick can
  change; ties by the lower index, as the kernels); for the lexicographic start and tie-break,
  the same loop on the cloud permuted into (x, y, z) order by three stable ``TopK`` sorts;
* ball query and the spatiotemporal ball query: a dense ``(B, M, N)`` distance block, the
  radius of every pair's ``|t' - t|`` by ``Gather``, ``TopK`` of the masked distances
  (``"nearest"``) or indices (``"first"``), padded as the kernels pad;
* kNN: the dense block and ``TopK`` (ties by lower index, as the kernels);
* the weighted gather-sum of feature propagation (``embedding_bag``, mode sum): one
  ``Gather`` of the rows and one ``ScatterND`` add into the bags (the exporter's own
  translation loops over the bags one by one: 16,384 ``Loop`` steps with a
  ``SequenceInsert`` each at seg-m's last layer on 2 x 8,192 points).

The graph does not check its input values (NaN, lengths) as the PyTorch ops do, and its
memory grows with queries x points (one dense block per search).
"""

from __future__ import annotations

import numpy as np
from onnxscript import opset18 as op

# the max_frame the ball-query op is given for direct grouping (chained grouping: frames - 1)
from ..ops.neighbors import MAX_FRAME
from .onnx_fps import fps_loop
from .onnx_graph import _arange, _coords, _ints, _scalar
from .onnx_search import block_ball_query, block_knn

def _count(v):
    """A count as a 0-d int64 tensor: a Python int, or the traced value of a size that depends on
    an input's (P4DConv's ``N // spatial_stride`` anchors)."""
    return _scalar(v) if isinstance(v, int) else v


def _fixed_dim(x, axis: int) -> int | None:
    """The size of ``x``'s ``axis`` where the graph fixes it, else None."""
    try:
        d = x.shape[axis]
    except (AttributeError, IndexError, TypeError):
        return None
    return d if isinstance(d, int) else None


def _lex_order(px, py, pz, BN, N):
    """(B, N) the points' indices in (x, y, z) order, ties by index: three stable sorts
    (``TopK`` puts equal values in index order), least significant key first."""
    order = op.Expand(op.Unsqueeze(_arange(N), _ints(0)), BN)
    for coord in (pz, py, px):
        key = op.GatherElements(coord, order, axis=1)
        _, perm = op.TopK(key, N, axis=1, largest=0, sorted=1)
        order = op.GatherElements(order, perm, axis=1)
    return order


def farthest_point_sample(xyz, npoint: int, lengths=None, start: int = -1, random_u=None, allow_repeat: bool = False,
                          backend: str = "auto"):
    px, py, pz = _coords(xyz)
    n_fixed = _fixed_dim(xyz, 1)
    shape = op.Shape(xyz)
    B, N = op.Slice(shape, _ints(0), _ints(1)), op.Slice(shape, _ints(1), _ints(2))
    BN = op.Concat(B, N, axis=0)
    ar = op.Unsqueeze(_arange(N), _ints(0))  # (1, N)
    lens = op.Expand(N, B) if lengths is None else lengths  # (B,)
    valid = op.Less(ar, op.Unsqueeze(lens, _ints(1)))  # (B, N)
    inf = op.CastLike(op.Constant(value_float=float("inf")), px)
    mind0 = op.Where(valid, op.Expand(inf, BN), op.Expand(op.Neg(inf), BN))
    steps = _scalar(npoint - 1) if isinstance(npoint, int) else op.Sub(npoint, _scalar(1))
    if start == -1:
        # lexicographic start and ties: sample the cloud permuted into (x, y, z) order, where
        # ArgMax's first maximum is the lexicographically smallest, then map back
        order = _lex_order(px, py, pz, BN, N)
        qx, qy, qz, qvalid = (op.GatherElements(c, order, axis=1) for c in (px, py, pz, op.Cast(valid, to=7)))
        qmind = op.Where(op.Cast(qvalid, to=9), op.Expand(inf, BN), op.Expand(op.Neg(inf), BN))
        first = op.ArgMax(qvalid, axis=1, keepdims=1)  # the first valid point in that order
        out = op.GatherElements(order, fps_loop(qx, qy, qz, qmind, first, steps, B, N, n_fixed), axis=1)
    else:
        if start == -2:  # random: min(floor(u * len), len - 1)
            s = op.Cast(op.Mul(random_u, op.Cast(lens, to=11)), to=7)
            s = op.Min(s, op.Sub(lens, _ints(1)))
        else:
            s = op.Expand(_ints(start), B)
        out = fps_loop(px, py, pz, mind0, op.Unsqueeze(s, _ints(1)), steps, B, N, n_fixed)
    counts = op.Min(lens, _count(npoint))  # clouds of fewer points cycle their sequence
    j = op.Unsqueeze(op.Range(_scalar(0), _count(npoint), _scalar(1)), _ints(0))
    return op.GatherElements(out, op.Mod(j, op.Unsqueeze(counts, _ints(1))), axis=1)


def ball_query(query, points, query_time=None, point_time=None, query_lengths=None, point_lengths=None,
               radii=(1.0,), scalar_radius: bool = False, nsample: int = 1, nearest: bool = True, max_frame: int = 0,
               backend: str = "auto"):
    r2 = (np.asarray(radii, dtype=np.float32) * np.asarray(radii, dtype=np.float32)).astype(np.float32)
    chained = point_time is not None and max_frame != MAX_FRAME  # the query's position in every candidate's frame
    if point_time is None or scalar_radius:
        r2 = r2[:1]
    return block_ball_query(query, points, query_time, point_time, query_lengths, point_lengths, r2,
                            point_time is None or scalar_radius, chained, nsample, nearest)


def knn(query, points, query_lengths=None, point_lengths=None, k: int = 1, backend: str = "auto"):
    return block_knn(query, points, query_lengths, point_lengths, k)


def embedding_bag(weight, indices, offsets, scale_grad_by_freq: bool = False, mode: int = 0, sparse: bool = False,
                  per_sample_weights=None, include_last_offset: bool = False, padding_idx=None):
    """``aten.embedding_bag.padding_idx`` in mode sum without a padding index, vectorised: each
    index's bag is the count of bag starts at or before it (a scatter of ones at the starts
    and a cumulative sum), the weighted rows are added into their bags by one ``ScatterND``. Other
    modes go to the exporter's own translation. Returns the op's four outputs; the last three
    hold zeros of their shapes, as the exporter's (the network reads the first only)."""
    from onnxscript.function_libs.torch_lib.ops.core import aten_embedding_bag_padding_idx

    if mode != 0 or padding_idx not in (None, -1):
        return aten_embedding_bag_padding_idx(weight, indices, offsets, scale_grad_by_freq, mode, sparse,
                                              per_sample_weights, include_last_offset, padding_idx)
    rows = op.Gather(weight, indices, axis=0)  # (L, C)
    if per_sample_weights is not None:
        rows = op.Mul(rows, op.Unsqueeze(per_sample_weights, _ints(1)))
    L = op.Shape(indices)
    starts = op.Slice(offsets, _ints(0), _ints(-1)) if include_last_offset else offsets
    nb = op.Shape(starts)
    # marks[s] += 1 for every bag start after the first (starts may repeat: empty bags; may be L)
    marks = op.ScatterElements(op.Expand(_ints(0), op.Add(L, _ints(1))), op.Slice(starts, _ints(1), op.Shape(starts)),
                               op.Expand(_ints(1), op.Sub(nb, _ints(1))), axis=0, reduction="add")
    bag = op.Slice(op.CumSum(marks, _scalar(0)), _ints(0), L)  # (L,) the bag of each index
    C = op.Shape(weight, start=1, end=2)
    out = op.ScatterND(op.Expand(op.CastLike(op.Constant(value_float=0.0), weight), op.Concat(nb, C, axis=0)),
                       op.Unsqueeze(bag, _ints(1)), rows, reduction="add")  # row i of rows into bag[i]
    zeros = op.Expand(_ints(0), nb)
    return out, op.Expand(_ints(0), op.Constant(value_ints=[0])), zeros, zeros


def translations(search: str = "blocks") -> dict:
    """``custom_translation_table`` for ``torch.onnx.export``. ``search``: ``"blocks"`` (the
    default: each block of centres among the points of its box, :mod:`meteornet.deploy.onnx_search`)
    or ``"dense"`` (one centres x points block per search, :mod:`meteornet.deploy.onnx_dense`):
    the same indices, counts and distances."""
    import torch

    from .. import ops  # noqa: F401 - registers the ops

    if search not in ("blocks", "dense"):
        raise ValueError(f"search must be 'blocks' or 'dense', got {search!r}")
    if search == "dense":
        from .onnx_dense import dense_ball_query as ball, dense_knn as near
    else:
        ball, near = ball_query, knn
    m = torch.ops.meteornet
    return {m.farthest_point_sample.default: farthest_point_sample, m.ball_query.default: ball, m.knn.default: near,
            torch.ops.aten.embedding_bag.padding_idx: embedding_bag}
