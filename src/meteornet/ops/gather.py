"""Index helpers: gathering rows by neighbour indices (differentiable in the values)."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ._validate import check_lengths, checking_values


def gather(values: Tensor, idx: Tensor, lengths: Tensor | None = None) -> Tensor:
    """Rows of ``values`` picked by ``idx``, per batch element.

    Args:
        values: ``(B, N, C)`` or ``(B, N)``.
        idx: ``(B, *S)`` integer indices into dim 1 of ``values``, each in ``[0, N)`` (or
            ``[0, lengths[b])``); an index outside is refused (it would read another cloud's row).
        lengths: optional ``(B,)`` valid rows per cloud.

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
    if idx.device != values.device:
        raise ValueError(f"values and idx must be on one device, got values on {values.device}, idx on {idx.device}")
    B, N = values.shape[:2]
    S = math.prod(idx.shape[1:])  # indices per cloud (reshape(B, -1) is ambiguous for B = 0)
    if idx.numel() and checking_values():  # inside a network the indices come from its own ops
        lo, hi = int(idx.min()), int(idx.max())
        if lo < 0 or hi >= N:
            bad = lo if lo < 0 else hi
            raise ValueError(f"idx holds {bad}, outside [0, {N}) (the {N} rows of values)")
        if lengths is not None:
            lens = check_lengths("lengths", lengths, B, N, values.device)
            if lens is not None:
                over = idx.reshape(B, S) >= lens.to(idx.device).unsqueeze(1)
                if bool(over.any()):
                    b = int(over.any(1).nonzero()[0])
                    raise ValueError(f"idx of cloud {b} holds {int(idx.reshape(B, S)[b].max())}, outside its "
                                     f"lengths[{b}] = {int(lens[b])} rows")
    # one index_select over the flattened batch: a row copy per index, several times
    # faster than torch.gather with an expanded index on CPU (benchmarks/bench_ops.py)
    flat = idx.reshape(B, S).long()
    if B > 1:
        flat = flat + torch.arange(B, device=idx.device).unsqueeze(1) * N
    rows = values.reshape(B * N, *values.shape[2:]).index_select(0, flat.reshape(-1))
    return rows.reshape(*idx.shape, *values.shape[2:])
