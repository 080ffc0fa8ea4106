"""Flattening a sequence batch ``(B, T, N, ...)`` into one cloud per sample."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ..ops._validate import check_float, check_int_tensor


class FlatSequence(NamedTuple):
    """A sequence batch as one cloud per sample, valid points first.

    Attributes:
        xyz: ``(B, T * N, 3)``; time ``(B, T * N)`` int64 frame of every point;
        features: ``(B, T * N, C)`` or None; lengths: ``(B,)`` valid points per sample
            (None when every frame is full); order: ``(B, T * N)`` position ``t * N + i``
            of every flat point in the input (None when the identity).
    """

    xyz: Tensor
    time: Tensor
    features: Tensor | None
    lengths: Tensor | None
    order: Tensor | None


def frame_index(B: int, T: int, N: int, device) -> Tensor:
    """``(B, T * N)`` int64: the frame of every point of T frames of N points laid end to end
    (not ``repeat_interleave``, whose ONNX translation fails for a symbolic N)."""
    return torch.arange(T, device=device).view(T, 1).expand(T, N).reshape(1, T * N).expand(B, T * N)


def valid_first(valid: Tensor) -> Tensor:
    """``valid (B, M)`` bool -> ``(B, M)`` int64 order: the indices of the valid entries in
    order, then those of the others in order (what a stable sort of ``~valid`` gives). Written
    with cumulative sums and one scatter, not a sort: ONNX has no stable sort, and this is one
    pass where a sort is M log M."""
    B, M = valid.shape
    v = valid.to(torch.long)
    dest = torch.where(valid, v.cumsum(1) - 1, v.sum(1, keepdim=True) + (1 - v).cumsum(1) - 1)
    ar = torch.arange(M, device=valid.device).expand(B, M)
    return torch.zeros_like(dest).scatter(1, dest, ar)


def flatten_frames(points: Tensor, features: Tensor | None = None, lengths: Tensor | None = None) -> FlatSequence:
    """``points (B, T, N, 3)``, ``features (B, T, N, C)``, ``lengths (B, T)`` -> FlatSequence.

    With ragged frames the valid points of all frames are moved to the front (frame by
    frame, in order), so that the ops' ``lengths`` convention applies."""
    check_float("points", points, shape=(None, None, None, 3))
    B, T, N, _ = points.shape
    if T == 0 or N == 0:
        raise ValueError(f"points must hold at least one frame of at least one point, got shape {tuple(points.shape)}")
    if features is not None:
        check_float("features", features, shape=(B, T, N, None))
    time = frame_index(B, T, N, points.device)
    xyz = points.reshape(B, T * N, 3)
    feats = None if features is None else features.reshape(B, T * N, -1)
    if lengths is None:
        return FlatSequence(xyz, time, feats, None, None)
    lengths = check_int_tensor("lengths", lengths, shape=(B, T), low=1, high=N).to(points.device)
    valid = (torch.arange(N, device=points.device).view(1, 1, N) < lengths.unsqueeze(-1)).reshape(B, T * N)
    order = valid_first(valid)
    pick = lambda x: torch.gather(x, 1, order.view(B, -1, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:]))
    return FlatSequence(
        pick(xyz), torch.gather(time, 1, order), None if feats is None else pick(feats), lengths.sum(1), order
    )


def unflatten_frames(values: Tensor, flat: FlatSequence, T: int, N: int) -> Tensor:
    """Per-point outputs ``(B, T * N, C)`` in flat order -> ``(B, T, N, C)`` in input order
    (padded points get zeros)."""
    B, _, C = values.shape
    if flat.order is None:
        return values.reshape(B, T, N, C)
    out = values.new_zeros((B, T * N, C))
    valid = torch.arange(T * N, device=values.device).unsqueeze(0) < flat.lengths.unsqueeze(1)
    src = torch.where(valid.unsqueeze(-1), values, torch.zeros_like(values))
    out = out.scatter(1, flat.order.unsqueeze(-1).expand(-1, -1, C), src)
    return out.reshape(B, T, N, C)
