import math

import pytest
import torch

from meteornet.metrics import (
    accuracy,
    clip_to_sequence,
    confusion_matrix,
    per_class_accuracy,
    scene_flow_metrics,
    segmentation_scores,
)


def test_confusion_and_accuracy_by_hand():
    target = torch.tensor([0, 0, 1, 1, 1, 2, 2, 255])
    pred = torch.tensor([0, 1, 1, 1, 0, 2, 0, 2])
    cm = confusion_matrix(pred, target, 3, ignore_index=255)
    assert cm.tolist() == [[1, 1, 0], [1, 2, 0], [1, 0, 1]]
    assert accuracy(pred, target, ignore_index=255) == pytest.approx(4 / 7)
    assert per_class_accuracy(cm).tolist() == pytest.approx([1 / 2, 2 / 3, 1 / 2])
    with pytest.raises(ValueError, match=r"target holds labels outside \[0, 3\)"):
        confusion_matrix(pred, target, 3)
    with pytest.raises(TypeError, match="pred must be an integer tensor"):
        accuracy(pred.float(), target)


def test_segmentation_scores_by_hand():
    target = torch.tensor([0, 0, 1, 1, 1, 2, 2, 255])
    pred = torch.tensor([0, 1, 1, 1, 0, 2, 0, 2])
    s = segmentation_scores(pred, target, 4, ignore_index=255)
    # class 0: tp 1, fp 2 (rows 1, 2 predicted 0), fn 1 -> 1/4; class 1: tp 2, fp 1, fn 1 -> 2/4;
    # class 2: tp 1, fp 0, fn 1 -> 1/2; class 3: never present nor predicted -> NaN
    assert s.iou[:3].tolist() == pytest.approx([0.25, 0.5, 0.5])
    assert math.isnan(s.iou[3]) and math.isnan(s.acc[3])
    assert s.miou == pytest.approx((0.25 + 0.5 + 0.5) / 3)
    assert s.macc == pytest.approx((1 / 2 + 2 / 3 + 1 / 2) / 3)
    assert s.overall == pytest.approx(4 / 7)


def test_a_class_predicted_but_absent_from_the_truth_scores_zero():
    """The released Synthia evaluation and torchmetrics score it 0 accuracy (default); "all"
    is the released script's means over every class; "skip" leaves classes absent from the
    truth out of mAcc."""
    target = torch.tensor([0, 0, 1, 1])
    pred = torch.tensor([0, 2, 1, 1])  # class 2 is predicted once, never true; class 3 never appears
    s = segmentation_scores(pred, target, 4)
    assert s.acc.tolist()[:3] == [0.5, 1.0, 0.0] and math.isnan(s.acc[3])
    assert s.macc == pytest.approx(1.5 / 3) and s.miou == pytest.approx((0.5 + 1.0 + 0.0) / 3)
    every = segmentation_scores(pred, target, 4, absent="all")
    assert every.acc.tolist() == [0.5, 1.0, 0.0, 0.0] and every.macc == pytest.approx(1.5 / 4)
    assert every.miou == pytest.approx(1.5 / 4)
    skip = segmentation_scores(pred, target, 4, absent="skip")
    assert skip.macc == pytest.approx(1.5 / 2)
    with pytest.raises(ValueError, match="absent must be one of"):
        segmentation_scores(pred, target, 4, absent="zero")


def test_clip_averaging():
    logits = torch.tensor([[2.0, 0.0], [0.0, 0.1], [0.0, 3.0], [1.0, 1.0]])
    ids = torch.tensor([7, 7, 9, 9])
    uniq, probs = clip_to_sequence(logits, ids)
    sm = torch.softmax(logits.double(), 1)
    assert uniq.tolist() == [7, 9]
    assert torch.allclose(probs[0], sm[0] + sm[1]) and torch.allclose(probs[1], sm[2] + sm[3])
    assert probs.argmax(1).tolist() == [0, 1]


def test_scene_flow_by_hand():
    target = torch.tensor([[1.0, 0, 0], [0, 0, 0], [2.0, 0, 0], [0, 0, 10.0], [1, 0, 0]])
    pred = torch.tensor([[1.04, 0, 0], [0, 0.2, 0], [2.5, 0, 0], [0, 0, 11.5], [5, 0, 0]])
    mask = torch.tensor([True, True, True, True, False])
    m = scene_flow_metrics(pred, target, mask)
    epe = torch.tensor([0.04, 0.2, 0.5, 1.5], dtype=torch.float64)
    assert m["count"] == 4
    assert m["epe"] == pytest.approx(float(epe.mean()))
    assert m["epe_std"] == pytest.approx(float(epe.std(unbiased=False)))
    # relative errors: 0.04, inf (zero gt), 0.25, 0.15
    assert m["acc_strict"] == pytest.approx(1 / 4)  # only the first (0.04 < 0.05)
    assert m["acc_relaxed"] == pytest.approx(1 / 4)  # 0.2 m is not < 0.1, its rel is inf
    assert m["outlier"] == pytest.approx(3 / 4)  # 0.2 (rel inf), 0.5, 1.5
    assert m["outlier_1m"] == pytest.approx(1 / 4)
    assert m["outlier@0.3"] == pytest.approx(2 / 4) and m["outlier@1"] == pytest.approx(1 / 4)
    exact = scene_flow_metrics(target, target)
    assert exact["epe"] == 0 and exact["acc_strict"] == 1 and exact["outlier"] == 0
    empty = scene_flow_metrics(pred, target, torch.zeros(5, dtype=torch.bool))
    assert empty["count"] == 0 and math.isnan(empty["epe"])
    with pytest.raises(ValueError, match=r"mask must have shape \(5,\)"):
        scene_flow_metrics(pred, target, mask[:3])
    with pytest.raises(ValueError, match="target must have size"):
        scene_flow_metrics(pred, target[:4])
