"""What each task feeds the model, its loss and its metrics (the engine knows none of this).

* ``cls`` (action recognition): cross-entropy on every clip; evaluation reports clip
  accuracy and sequence accuracy, the sequence prediction summing the softmax of all its
  clips (the supplementary's protocol), and the per-class accuracy of sequences.
* ``seg`` (semantic segmentation): cross-entropy over every point of every frame, each
  point weighted by ``1 / log(1.2 + freq)`` of its class (frequencies of the training
  labels) and averaged over the points with non-zero weight, as the original code
  (``tf.losses`` "sum by non-zero weights"); evaluation on the newest frame ``T-1`` (the
  frame a sample stands for): IoU per class, mIoU, mAcc, overall accuracy.
* ``flow`` (scene flow): masked squared-L2 loss on the reference frame's points (mean of
  ``||pred - gt||^2`` over valid points); evaluation with
  :func:`meteornet.metrics.scene_flow_metrics` (both conventions). A model with
  chained-flow grouping gets the batch's ``backward_flow`` with the last frame's zeroed:
  it is the inverse of the target.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .config import RunConfig

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .metrics import (
    clip_to_sequence,
    confusion_matrix,
    per_class_accuracy,
    scene_flow_metrics,
)
from .metrics.segmentation import scores_from_confusion


def _features(batch: dict) -> Tensor | None:
    return batch.get("features")


def _grouping(model: nn.Module) -> str:
    return getattr(getattr(model, "module", model), "grouping", "direct")  # through a DDP wrapper


def _backward_flow(batch: dict) -> Tensor:
    if "backward_flow" not in batch:
        raise ValueError("chained-flow grouping needs the backward flow of every frame (batch key 'backward_flow'), "
                         "which this dataset does not provide; use model.grouping=direct")
    return batch["backward_flow"]


class Task:
    name = ""
    main_metric = ""
    higher_is_better = True

    def setup(self, model: nn.Module, train_set: Any | None, rc: "RunConfig") -> None:
        """Called once before training (e.g. class weights from the training labels); ``rc``:
        the run's typed configuration."""

    def state(self) -> dict:
        return {}

    def load_state(self, state: dict) -> None:
        pass

    def forward(self, model: nn.Module, batch: dict) -> Tensor:
        raise NotImplementedError

    def loss(self, out: Tensor, batch: dict) -> Tensor:
        raise NotImplementedError

    def meter(self) -> Meter:
        raise NotImplementedError

    def predictions(self, out: Tensor) -> dict[str, Tensor]:
        raise NotImplementedError


class Meter:
    def update(self, out: Tensor, batch: dict) -> None:
        raise NotImplementedError

    def compute(self) -> dict[str, Any]:
        raise NotImplementedError


class Classification(Task):
    name, main_metric = "cls", "seq_acc"

    def forward(self, model, batch):
        return model(batch["points"], _features(batch))  # (B, K)

    def loss(self, out, batch):
        return F.cross_entropy(out, batch["label"])

    def meter(self):
        return _ClsMeter()

    def predictions(self, out):
        return {"probabilities": out.softmax(-1), "label": out.argmax(-1)}


class _ClsMeter(Meter):
    def __init__(self):
        self.logits, self.labels, self.seq = [], [], []

    def update(self, out, batch):
        self.logits.append(out.detach().float().cpu())
        self.labels.append(batch["label"].cpu())
        self.seq.append(batch["sequence_id"].cpu())

    def compute(self):
        logits, labels, seq = torch.cat(self.logits), torch.cat(self.labels), torch.cat(self.seq)
        K = logits.shape[1]
        clip_acc = float((logits.argmax(1) == labels).double().mean())
        ids, summed = clip_to_sequence(logits, seq)
        seq_pred = summed.argmax(1)
        seq_label = torch.zeros(int(seq.max()) + 1, dtype=torch.long)
        seq_label[seq] = labels  # every clip of a sequence has its label
        seq_label = seq_label[ids]
        conf = confusion_matrix(seq_pred, seq_label, K)
        return {
            "clip_acc": clip_acc,
            "seq_acc": float((seq_pred == seq_label).double().mean()),
            "num_clips": int(labels.numel()),
            "num_sequences": int(ids.numel()),
            "per_class_acc": per_class_accuracy(conf).tolist(),
        }


class Segmentation(Task):
    name, main_metric = "seg", "miou"

    def __init__(self, num_classes: int, ignore_index: int = -1, absent: str = "predicted"):
        self.num_classes, self.ignore_index, self.absent = num_classes, ignore_index, absent
        self.class_weights: Tensor | None = None

    def setup(self, model, train_set, rc):
        if rc.train.class_weights == "none" or train_set is None:
            self.class_weights = None
            return
        counts = torch.zeros(self.num_classes, dtype=torch.float64)
        for i in range(len(train_set)):
            lab = train_set[i]["labels"].reshape(-1)
            lab = lab[lab != self.ignore_index]
            if lab.numel() and (int(lab.min()) < 0 or int(lab.max()) >= self.num_classes):
                raise ValueError(f"training sample {i} has labels outside [0, {self.num_classes})")
            counts += torch.bincount(lab, minlength=self.num_classes).double()
        freq = counts / counts.sum()
        self.class_weights = (1.0 / torch.log(1.2 + freq)).float()

    def state(self):
        return {"class_weights": self.class_weights}

    def load_state(self, state):
        self.class_weights = state.get("class_weights")

    def forward(self, model, batch):
        kw = {}
        if _grouping(model) == "chained":
            kw["backward_flow"] = _backward_flow(batch)
        return model(batch["points"], _features(batch), **kw)  # (B, T, N, K)

    def loss(self, out, batch):
        labels = batch["labels"].reshape(-1)
        logits = out.reshape(-1, out.shape[-1])
        valid = labels != self.ignore_index
        per = F.cross_entropy(logits, labels.clamp_min(0), reduction="none")
        w = valid.to(per.dtype)
        if self.class_weights is not None:
            w = w * self.class_weights.to(per.device)[labels.clamp_min(0)]
        return (per * w).sum() / (w > 0).sum().clamp_min(1)

    def meter(self):
        return _SegMeter(self.num_classes, self.ignore_index, self.absent)

    def predictions(self, out):
        return {"labels": out.argmax(-1), "probabilities": out.softmax(-1)}


class _SegMeter(Meter):
    def __init__(self, num_classes, ignore_index, absent="predicted"):
        self.K, self.ignore, self.absent = num_classes, ignore_index, absent
        self.conf = torch.zeros(num_classes, num_classes, dtype=torch.long)

    def update(self, out, batch):
        pred = out[:, -1].argmax(-1)  # the newest frame
        self.conf += confusion_matrix(pred, batch["labels"][:, -1], self.K, self.ignore)

    def compute(self):
        s = scores_from_confusion(self.conf, self.absent)
        return {"miou": s.miou, "macc": s.macc, "overall_acc": s.overall, "iou": s.iou.tolist(), "acc": s.acc.tolist()}


class SceneFlow(Task):
    """Scene flow. ``backward_flow`` (chained-flow grouping's input): ``"given"`` reads the
    batch's (a dataset's exact or precomputed flows), ``"icp"`` estimates each frame's as the
    rigid motion point-to-point ICP finds onto the frame before it
    (:func:`meteornet.ops.rigid.rigid_backward_flow`: an odometry from the clouds alone), ``"zero"``
    gives none (to measure how much a network leans on them)."""

    name, main_metric, higher_is_better = "flow", "epe", False

    def __init__(self, backward_flow: str = "given"):
        if backward_flow not in ("given", "icp", "zero"):
            raise ValueError(f"backward_flow must be 'given', 'icp' or 'zero', got {backward_flow!r}")
        self.backward_flow = backward_flow

    def forward(self, model, batch):
        kw = {}
        if _grouping(model) == "chained":
            if self.backward_flow == "icp":
                from .ops.rigid import rigid_backward_flow

                bf = rigid_backward_flow(batch["points"])
            elif self.backward_flow == "zero":
                bf = torch.zeros_like(batch["points"])
            else:
                bf = _backward_flow(batch).clone()
            bf[:, -1] = 0  # frame T-1 -> T-2 is the inverse of the target: never shown
            kw["backward_flow"] = bf
        return model(batch["points"], _features(batch), **kw)  # (B, N, 3)

    def loss(self, out, batch):
        err = (out - batch["flow"]).square().sum(-1)
        m = batch["mask"].to(err.dtype)
        return (err * m).sum() / m.sum().clamp_min(1)

    def meter(self):
        return _FlowMeter()

    def predictions(self, out):
        return {"flow": out}


class _FlowMeter(Meter):
    """Metrics over the valid points; where the batches mark points of moving objects
    (``moving``, e.g. ``lidar_flow``), also ``epe_moving``, ``acc_strict_moving``,
    ``acc_relaxed_moving``, ``count_moving`` over those and ``epe_static`` over the others, and
    ``static_offset``: the mean over samples of the norm of a sample's mean error on its static
    points, the part of the error that every static point of a scene shares (on driving data, how
    far the scene's ego motion is off; 0 for a prediction right up to zero-mean noise)."""

    def __init__(self):
        self.pred, self.gt, self.moving, self.offsets = [], [], [], []

    def update(self, out, batch):
        m = batch["mask"].bool()
        self.pred.append(out.detach()[m].double().cpu())
        self.gt.append(batch["flow"][m].double().cpu())
        if "moving" in batch:
            self.moving.append(batch["moving"].bool()[m].cpu())
            err = (out.detach() - batch["flow"]).double().cpu()
            static = (m & ~batch["moving"].bool()).cpu().double()
            n = static.sum(1)  # each sample's static points: their mean error, the samples with any
            mean = (err * static[..., None]).sum(1) / n.clamp_min(1)[:, None]
            self.offsets += mean.norm(dim=-1)[n > 0].tolist()

    def compute(self):
        pred, gt = torch.cat(self.pred), torch.cat(self.gt)
        out = scene_flow_metrics(pred, gt)
        if self.moving and len(self.moving) == len(self.pred):
            mov = torch.cat(self.moving)
            on = scene_flow_metrics(pred, gt, mov)
            out.update(epe_moving=on["epe"], acc_strict_moving=on["acc_strict"], acc_relaxed_moving=on["acc_relaxed"],
                       count_moving=on["count"], epe_static=scene_flow_metrics(pred, gt, ~mov)["epe"])
            if self.offsets:
                out["static_offset"] = sum(self.offsets) / len(self.offsets)
        return out


def build_task(rc: "RunConfig") -> Task:
    """The task of the run's typed configuration (:class:`meteornet.config.RunConfig`; a dict
    becomes typed at its boundary: ``build_task(as_run_config(cfg))``)."""
    from .config import RunConfig

    if not isinstance(rc, RunConfig):
        raise TypeError(f"build_task takes a RunConfig (as_run_config(cfg) of a dict), got {type(rc).__name__}")
    task = rc.task
    if task == "cls":
        return Classification()
    if task == "seg":
        num_classes = rc.model.get("num_classes")
        if num_classes is None:
            from .models import model_defaults

            num_classes = model_defaults(rc.model["name"]).get("num_classes")
        return Segmentation(int(num_classes), rc.data.ignore_index, rc.eval.absent_classes)
    if task == "flow":
        return SceneFlow()
    raise ValueError(f"unknown task {task!r}")

