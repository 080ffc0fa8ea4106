"""The small ONNX graph pieces the translations of :mod:`meteornet.deploy.onnx_ops`,
:mod:`~meteornet.deploy.onnx_search` and :mod:`~meteornet.deploy.onnx_dense` share."""

from __future__ import annotations

from onnxscript import opset18 as op


def _ints(*v: int):
    return op.Constant(value_ints=list(v))


def _scalar(v: int):
    return op.Constant(value_int=v)


def _arange(n):
    """0 .. n-1 for a 1-element int64 tensor ``n``."""
    return op.Range(_scalar(0), op.Squeeze(n, _ints(0)), _scalar(1))


def _coords(x):
    """(B, N, 3) -> three (B, N)."""
    a, b, c = op.Split(x, num_outputs=3, axis=-1)
    return op.Squeeze(a, _ints(-1)), op.Squeeze(b, _ints(-1)), op.Squeeze(c, _ints(-1))


def _sq(dx, dy, dz):
    """``dx^2 + dy^2 + dz^2`` summed x, y, z: the kernels' float operations."""
    return op.Add(op.Add(op.Mul(dx, dx), op.Mul(dy, dy)), op.Mul(dz, dz))
