"""Semantic segmentation: IoU per class, mIoU, mAcc, overall accuracy."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .classification import confusion_matrix


class SegmentationScores(NamedTuple):
    """iou / acc: ``(num_classes,)`` float64, NaN for classes absent from both prediction
    and target (IoU) or from the target (acc); miou / macc: means over the classes that are
    not NaN; overall: point accuracy; confusion: the matrix they come from."""

    iou: Tensor
    acc: Tensor
    miou: float
    macc: float
    overall: float
    confusion: Tensor


def scores_from_confusion(confusion: Tensor) -> SegmentationScores:
    c = confusion.double()
    tp = torch.diag(c)
    union = c.sum(0) + c.sum(1) - tp
    iou = tp / union  # 0/0 -> NaN for a class never seen nor predicted
    acc = tp / c.sum(1)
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
    pred: Tensor, target: Tensor, num_classes: int, ignore_index: int | None = None
) -> SegmentationScores:
    """Scores of per-point predictions (any shape, flattened); points whose target is
    ``ignore_index`` (e.g. Synthia's Void) are left out."""
    return scores_from_confusion(confusion_matrix(pred, target, num_classes, ignore_index))


__all__ = ["SegmentationScores", "scores_from_confusion", "segmentation_scores"]
