"""BatchNorm with statistics over all processes, on any device (``torch.nn.SyncBatchNorm``
runs on GPUs only).

In training under an initialised ``torch.distributed`` group, the batch mean and variance
are computed from the sums over every process (a differentiable ``all_reduce``, so the
backward pass is that of one BatchNorm over the whole global batch); otherwise it is
``nn.BatchNorm1d``. With it, DDP training on N processes with batch b each computes what
one process computes with batch N * b.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import Tensor, nn


class _AllReduceSum(torch.autograd.Function):
    """Sum over every process, differentiable: the gradient of a sum is the sum of the
    gradients (torch.distributed.nn.functional.all_reduce is deprecated)."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        out = x.clone()
        dist.all_reduce(out, op=dist.ReduceOp.SUM)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        g = grad.clone()
        dist.all_reduce(g, op=dist.ReduceOp.SUM)
        return g


class DistributedBatchNorm1d(nn.BatchNorm1d):
    def forward(self, x: Tensor) -> Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        if x.dim() != 2:
            raise ValueError(f"DistributedBatchNorm1d takes (rows, channels), got shape {tuple(x.shape)}")
        C = x.shape[1]
        xd = x.double()  # sums of squares over many rows: accumulate in float64
        n = torch.tensor([float(x.shape[0])], dtype=torch.float64, device=x.device)
        stats = _AllReduceSum.apply(torch.cat([xd.sum(0), (xd * xd).sum(0), n]))
        total = stats[-1]
        mean = stats[:C] / total
        var = (stats[C : 2 * C] / total - mean * mean).clamp_min(0)
        if self.track_running_stats:
            with torch.no_grad():
                m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked + 1)
                self.running_mean.mul_(1 - m).add_(m * mean.to(self.running_mean.dtype))
                unbiased = var * total / (total - 1).clamp_min(1)
                self.running_var.mul_(1 - m).add_(m * unbiased.to(self.running_var.dtype))
                self.num_batches_tracked.add_(1)
        y = (xd - mean) * torch.rsqrt(var + self.eps)
        y = y.to(x.dtype)
        if self.affine:
            y = y * self.weight + self.bias
        return y


def convert_batchnorm(module: nn.Module) -> nn.Module:
    """Replace every ``nn.BatchNorm1d`` of ``module`` by :class:`DistributedBatchNorm1d`,
    keeping parameters and running statistics (in place; returns ``module``)."""
    for name, child in module.named_children():
        if type(child) is nn.BatchNorm1d:
            new = DistributedBatchNorm1d(child.num_features, child.eps, child.momentum, child.affine, child.track_running_stats)
            new.load_state_dict(child.state_dict())
            new.to(next(iter(child.state_dict().values())).device)
            setattr(module, name, new)
        else:
            convert_batchnorm(child)
    return module
