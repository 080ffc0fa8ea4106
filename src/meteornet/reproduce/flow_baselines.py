"""The scene-flow baselines of the grids, evaluated, never trained:

* ``zero_flow``: every point stays where it is (EPE = the mean flow norm);
* ``mean_flow``: every point moves by the mean flow of the training split's valid points (one
  vector for all scenes; on driving data that is about the mean ego displacement, a prior a
  network trained with yaw augmentation cannot use);
* ``ego_flow``: every point moves as a static world would under the true ego motion (the items'
  ``ego_flow``: an oracle odometry; its error is the moving objects' own motion);
* ``icp_flow``: every point moves by the one rigid motion that aligns the reference frame with
  the next (point-to-point ICP, the "ICP (global)" baseline of FlowNet3D's paper): an odometry
  measured from the two clouds alone, no training.
"""

from __future__ import annotations

import torch
from torch import nn

from ..config import RunConfig, as_run_config
from ..data.registry import build_dataset
from ..engine.build import make_loader
from ..engine.evaluate import evaluate
from ..engine.trainer import plain
from ..ops.rigid import rigid_flow
from ..tasks import build_task


class ConstantFlow(nn.Module):
    """Predicts the same flow vector (zero by default) for every point of the reference frame."""

    def __init__(self, flow=(0.0, 0.0, 0.0)):
        super().__init__()
        self.register_buffer("flow", torch.as_tensor(flow, dtype=torch.float32).reshape(3))

    def forward(self, points, features=None):
        return self.flow.to(points.dtype).expand(points.shape[0], points.shape[2], 3)


class ICPFlow(nn.Module):
    """Every point of frame ``T-2`` moves by the rigid motion ICP finds from it to frame ``T-1``."""

    def __init__(self, iters: int = 40, max_dist: float = 1.0):
        super().__init__()
        self.iters, self.max_dist = iters, max_dist

    def forward(self, points, features=None):
        if points.ndim != 4 or points.shape[1] < 2:
            raise ValueError(f"ICPFlow needs points (B, T >= 2, N, 3), got {tuple(points.shape)}")
        pairs = zip(points[:, -2], points[:, -1])
        return torch.stack([rigid_flow(ref, nxt, self.iters, self.max_dist) for ref, nxt in pairs])


def _test_loader(rc: RunConfig):
    return make_loader(build_dataset(rc.data, rc.eval.split, rc.num_frames), 8)


def zero_flow_metrics(cfg: RunConfig | dict) -> dict:
    """The zero-flow baseline's metrics on the run's evaluation split."""
    rc = as_run_config(cfg)
    return plain(evaluate(ConstantFlow(), build_task(rc), _test_loader(rc), torch.device("cpu")))


def mean_training_flow(cfg: RunConfig | dict) -> torch.Tensor:
    """The mean flow vector (3,) over the valid points of the training split, unaugmented."""
    rc = as_run_config(cfg)
    total, count = torch.zeros(3, dtype=torch.float64), 0
    for batch in make_loader(build_dataset(rc.data, "train", rc.num_frames), 8):
        valid = batch["mask"].bool()
        total += batch["flow"][valid].double().sum(0)
        count += int(valid.sum())
    if count == 0:
        raise ValueError(f"the training split of {rc.data.name} has no valid flow point to average")
    return (total / count).float()


def mean_flow_metrics(cfg: RunConfig | dict) -> dict:
    """The mean-flow baseline's metrics on the evaluation split, and the vector it predicts."""
    rc = as_run_config(cfg)
    mean = mean_training_flow(rc)
    out = plain(evaluate(ConstantFlow(mean), build_task(rc), _test_loader(rc), torch.device("cpu")))
    return {**out, "mean_flow": [float(v) for v in mean]}


def ego_flow_metrics(cfg: RunConfig | dict) -> dict:
    """The ego-motion-only baseline's metrics: every point predicted to move as a static world
    would under the true ego motion (the item's ``ego_flow``)."""
    rc = as_run_config(cfg)
    meter = build_task(rc).meter()
    for batch in _test_loader(rc):
        if "ego_flow" not in batch:
            raise ValueError(f"the ego-flow baseline needs the items' ego_flow, which {rc.data.name} does not provide")
        meter.update(batch["ego_flow"], batch)
    return plain(meter.compute())


def icp_flow_metrics(cfg: RunConfig | dict) -> dict:
    """The ICP baseline's metrics: the rigid motion between the two newest frames, measured by
    point-to-point ICP on the clouds alone, applied to every point of the reference frame."""
    rc = as_run_config(cfg)
    return plain(evaluate(ICPFlow(), build_task(rc), _test_loader(rc), torch.device("cpu")))


#: name -> the function that scores it
BASELINES = {"zero_flow": zero_flow_metrics, "mean_flow": mean_flow_metrics, "ego_flow": ego_flow_metrics,
             "icp_flow": icp_flow_metrics}
