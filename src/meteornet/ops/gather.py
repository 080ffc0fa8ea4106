"""Index helpers: gathering rows by neighbour indices (differentiable in the values)."""

from __future__ import annotations

import torch
from torch import Tensor


def gather(values: Tensor, idx: Tensor) -> Tensor:
    """Rows of ``values`` picked by ``idx``, per batch element.

    Args:
        values: ``(B, N, C)`` or ``(B, N)``.
        idx: ``(B, *S)`` integer indices into dim 1 of ``values``.

    Returns:
        ``(B, *S, C)`` (or ``(B, *S)`` for 2-D ``values``), with
        ``out[b, s...] = values[b, idx[b, s...]]``. Gradients flow to ``values``;
        indices are not differentiable.
    """
    if not isinstance(values, Tensor) or not isinstance(idx, Tensor):
        raise TypeError("values and idx must be torch.Tensors")
    if values.dim() not in (2, 3):
        raise ValueError(f"values must have shape (B, N, C) or (B, N), got {tuple(values.shape)}")
    if idx.dim() < 1 or idx.shape[0] != values.shape[0]:
        raise ValueError(
            f"idx must have shape (B, ...) with B={values.shape[0]} as values, got {tuple(idx.shape)}"
        )
    if idx.is_floating_point() or idx.dtype == torch.bool:
        raise TypeError(f"idx must have an integer dtype, got {idx.dtype}")
    B, N = values.shape[:2]
    # one index_select over the flattened batch: a row copy per index, several times
    # faster than torch.gather with an expanded index on CPU (benchmarks/bench_ops.py)
    flat = idx.reshape(B, -1).long()
    if B > 1:
        flat = flat + torch.arange(B, device=idx.device).unsqueeze(1) * N
    rows = values.reshape(B * N, *values.shape[2:]).index_select(0, flat.reshape(-1))
    return rows.reshape(*idx.shape, *values.shape[2:])
