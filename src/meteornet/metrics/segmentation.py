"""Semantic segmentation: IoU per class, mIoU, mAcc, overall accuracy."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .classification import confusion_matrix


class SegmentationScores(NamedTuple):
    """iou / acc: ``(num_classes,)`` float64; miou / macc: their means over the classes that
    are not NaN; overall: point accuracy; confusion: the matrix they come from. Classes
    without any point in the target (see :func:`scores_from_confusion`'s ``absent``): by
    default a class that is predicted there scores 0 accuracy (and 0 IoU), as the released
    Synthia evaluation and torchmetrics do; one neither present nor predicted is NaN, left
    out of the means."""

    iou: Tensor
    acc: Tensor
    miou: float
    macc: float
    overall: float
    confusion: Tensor


ABSENT = ("predicted", "all", "skip")


def scores_from_confusion(confusion: Tensor, absent: str = "predicted") -> SegmentationScores:
    """Scores of a confusion matrix (rows: target, columns: prediction). ``absent`` says how
    classes without any target point count: ``"predicted"`` (default): 0 accuracy where the
    class is predicted, left out (NaN) where it is not, as torchmetrics' macro average;
    ``"all"``: every class counts, absent ones 0 in both IoU and accuracy, the released
    Synthia evaluation (``train_direct.py``: means over all classes); ``"skip"``: accuracy
    over the classes present in the target only."""
    if absent not in ABSENT:
        raise ValueError(f"absent must be one of {', '.join(ABSENT)}, got {absent!r}")
    c = confusion.double()
    tp = torch.diag(c)
    union = c.sum(0) + c.sum(1) - tp
    iou = tp / union  # 0/0 -> NaN for a class never seen nor predicted
    acc = tp / c.sum(1)  # NaN for a class absent from the target
    missing = c.sum(1) == 0
    if absent == "predicted":
        acc = torch.where(missing & (c.sum(0) > 0), torch.zeros_like(acc), acc)
    elif absent == "all":
        iou, acc = torch.nan_to_num(iou, nan=0.0), torch.nan_to_num(acc, nan=0.0)
    total = c.sum()
    return SegmentationScores(
        iou=iou,
        acc=acc,
        miou=float(iou[~iou.isnan()].mean()) if (~iou.isnan()).any() else float("nan"),
        macc=float(acc[~acc.isnan()].mean()) if (~acc.isnan()).any() else float("nan"),
        overall=float(tp.sum() / total) if total > 0 else float("nan"),
        confusion=confusion,
    )


def segmentation_scores(
    pred: Tensor, target: Tensor, num_classes: int, ignore_index: int | None = None, absent: str = "predicted"
) -> SegmentationScores:
    """Scores of per-point predictions (any shape, flattened); points whose target is
    ``ignore_index`` (e.g. Synthia's Void) are left out; ``absent`` as :func:`scores_from_confusion`."""
    return scores_from_confusion(confusion_matrix(pred, target, num_classes, ignore_index), absent)


__all__ = ["SegmentationScores", "scores_from_confusion", "segmentation_scores"]
