"""Evaluation metrics: classification, segmentation and scene flow.

All functions take tensors (any device) and return Python floats or CPU tensors; they
accumulate in float64/int64, so large evaluations are exact.
"""

from .classification import (
    accuracy,
    clip_to_sequence,
    confusion_matrix,
    per_class_accuracy,
)
from .flow import FLOW_THRESHOLDS, scene_flow_metrics
from .segmentation import SegmentationScores, segmentation_scores

__all__ = [
    "FLOW_THRESHOLDS",
    "SegmentationScores",
    "accuracy",
    "clip_to_sequence",
    "confusion_matrix",
    "per_class_accuracy",
    "scene_flow_metrics",
    "segmentation_scores",
]
