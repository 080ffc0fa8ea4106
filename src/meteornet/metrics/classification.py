"""Classification metrics, and clip-averaged sequence prediction (MSRAction3D protocol)."""

from __future__ import annotations

import torch
from torch import Tensor


def _labels(name: str, x: Tensor) -> Tensor:
    if not isinstance(x, Tensor) or x.is_floating_point() or x.dtype == torch.bool:
        raise TypeError(f"{name} must be an integer tensor, got {getattr(x, 'dtype', type(x).__name__)}")
    return x.reshape(-1).long().cpu()


def _pairs(pred: Tensor, target: Tensor, ignore_index: int | None) -> tuple[Tensor, Tensor]:
    """Flattened (pred, target) label pairs, without the ``ignore_index`` targets."""
    p, t = _labels("pred", pred), _labels("target", target)
    if p.shape != t.shape:
        raise ValueError(f"pred and target must have the same number of elements, got {p.numel()} and {t.numel()}")
    if ignore_index is not None:
        keep = t != ignore_index
        p, t = p[keep], t[keep]
    return p, t


def confusion_matrix(pred: Tensor, target: Tensor, num_classes: int, ignore_index: int | None = None) -> Tensor:
    """``(num_classes, num_classes)`` int64 counts, rows = true class, columns = predicted.
    Entries whose target equals ``ignore_index`` are left out; other labels must lie in
    ``[0, num_classes)``."""
    p, t = _pairs(pred, target, ignore_index)
    for name, x in (("pred", p), ("target", t)):
        if x.numel() and (int(x.min()) < 0 or int(x.max()) >= num_classes):
            raise ValueError(f"{name} holds labels outside [0, {num_classes}): min {int(x.min())}, max {int(x.max())}")
    return torch.bincount(t * num_classes + p, minlength=num_classes * num_classes).view(num_classes, num_classes)


def accuracy(pred: Tensor, target: Tensor, ignore_index: int | None = None) -> float:
    """Fraction of correct predictions (``ignore_index`` targets left out); NaN when empty."""
    p, t = _pairs(pred, target, ignore_index)
    return float((p == t).double().mean()) if t.numel() else float("nan")


def per_class_accuracy(confusion: Tensor) -> Tensor:
    """Recall of every class from a confusion matrix; NaN for classes that never occur."""
    c = confusion.double()
    return torch.diag(c) / c.sum(1)


def clip_to_sequence(logits: Tensor, sequence_ids: Tensor) -> tuple[Tensor, Tensor]:
    """Sequence prediction by summing the softmax of all clips of a sequence (the
    supplementary's evaluation for MSRAction3D).

    Args:
        logits: ``(num_clips, num_classes)``; sequence_ids: ``(num_clips,)`` integers.

    Returns:
        ``(unique ids (S,), summed probabilities (S, num_classes))``; argmax gives the
        sequence prediction.
    """
    if logits.dim() != 2:
        raise ValueError(f"logits must have shape (num_clips, num_classes), got {tuple(logits.shape)}")
    ids = _labels("sequence_ids", sequence_ids)
    if ids.numel() != logits.shape[0]:
        raise ValueError(f"sequence_ids must have one entry per clip ({logits.shape[0]}), got {ids.numel()}")
    uniq, inv = torch.unique(ids, return_inverse=True)
    probs = torch.softmax(logits.detach().double().cpu(), dim=1)
    summed = torch.zeros(len(uniq), logits.shape[1], dtype=torch.float64).index_add_(0, inv, probs)
    return uniq, summed
