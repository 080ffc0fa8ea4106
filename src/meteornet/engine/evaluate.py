"""Evaluation: the task's metrics of a model on a loader (optionally under bfloat16 autocast),
and how metrics are printed."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from ..tasks import Task
from .build import to_device



class _Autocast:
    """A task whose forward runs under bfloat16 autocast (outputs back in float32)."""

    def __init__(self, task: Task, device: torch.device):
        self._task, self._device = task, device

    def forward(self, model: nn.Module, batch: dict) -> torch.Tensor:
        with torch.autocast(self._device.type, dtype=torch.bfloat16):
            return self._task.forward(model, batch).float()

    def __getattr__(self, name: str):
        return getattr(self._task, name)


@torch.no_grad()
def evaluate(model: nn.Module, task: Task, loader, device: torch.device, progress: bool = False,
             bf16: bool = False) -> dict[str, Any]:
    """The task's metrics of ``model`` (in eval mode) on every batch of ``loader``;
    ``bf16``: the forward under bfloat16 autocast (AMX on recent Intel CPUs), outputs
    cast back to float32 for the metrics."""
    if bf16:
        task = _Autocast(task, device)  # type: ignore[assignment]
    was = model.training
    model.eval()
    meter = task.meter()
    it = loader
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(loader, desc="eval", leave=False, dynamic_ncols=True)
    for batch in it:
        batch = to_device(batch, device)
        meter.update(task.forward(model, batch), batch)
    model.train(was)
    return meter.compute()


def scalar_metrics(metrics: dict[str, Any]) -> dict[str, float]:
    return {k: v for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def format_metric(key: str, value: float) -> str:
    """A metric for printing: counts (``count``, ``num_*``) as integers, the rest to 4 places."""
    if isinstance(value, int) or key == "count" or key.startswith("num_"):
        return str(int(round(value)))
    return f"{value:.4f}"



def validate(model: nn.Module, task: Task, loader, device: torch.device) -> dict[str, float]:
    """The scalar validation metrics of ``model`` (``task.main_metric`` among them)."""
    return scalar_metrics(evaluate(model, task, loader, device))
