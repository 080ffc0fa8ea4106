"""Scene flow metrics on the end-point error (EPE), both conventions in use.

* The paper's (FlowNet3D / MeteorNet): mean and std of the EPE; accuracy = share of points
  with EPE < 0.1 m *or* relative error < 10 %; outliers = EPE > 1.0 m, and the
  supplementary's outlier ratios at thresholds 0.3 .. 1.0 m (EPE alone).
* The modern one (HPLFlowNet, PointPWC, ...): Acc3DS (strict) = EPE < 0.05 or rel < 5 %,
  Acc3DR (relaxed) = EPE < 0.1 or rel < 10 %, Outliers3D = EPE > 0.3 or rel > 10 %.

Relative error is ``EPE / ||gt||``; for a point with zero ground-truth flow it is +inf
(so only the absolute test can pass), with 0/0 counted as 0.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..ops._validate import check_float

#: the supplementary's outlier thresholds (m)
FLOW_THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def scene_flow_metrics(
    pred: Tensor, target: Tensor, mask: Tensor | None = None, thresholds: tuple[float, ...] = FLOW_THRESHOLDS
) -> dict[str, float]:
    """pred, target ``(..., 3)``; mask ``(...)`` bool (valid points) or None.

    Returns ``epe``, ``epe_std``, ``acc_strict`` (0.05 / 5 %), ``acc_relaxed``
    (0.1 / 10 %, the paper's "acc"), ``outlier`` (EPE > 0.3 or rel > 10 %, modern),
    ``outlier_1m`` (EPE > 1.0, the paper's "outlier"), ``outlier@T`` for every threshold,
    and ``count`` (valid points). Ratios are fractions in [0, 1]; NaN when nothing is valid.
    """
    check_float("pred", pred, shape=[None] * (pred.dim() - 1) + [3])
    check_float("target", target, shape=list(pred.shape))
    err = (pred.detach().double() - target.detach().double()).norm(dim=-1)
    norm = target.detach().double().norm(dim=-1)
    if mask is not None:
        if tuple(mask.shape) != tuple(err.shape):
            raise ValueError(f"mask must have shape {tuple(err.shape)}, got {tuple(mask.shape)}")
        keep = mask.bool()
        err, norm = err[keep], norm[keep]
    err, norm = err.reshape(-1).cpu(), norm.reshape(-1).cpu()
    n = err.numel()
    if n == 0:
        nan = float("nan")
        return {"epe": nan, "epe_std": nan, "acc_strict": nan, "acc_relaxed": nan, "outlier": nan,
                "outlier_1m": nan, **{f"outlier@{t:g}": nan for t in thresholds}, "count": 0}
    rel = torch.where(norm > 0, err / norm, torch.where(err > 0, torch.inf, 0.0))
    out = {
        "epe": float(err.mean()),
        "epe_std": float(err.std(unbiased=False)),
        "acc_strict": float(((err < 0.05) | (rel < 0.05)).double().mean()),
        "acc_relaxed": float(((err < 0.1) | (rel < 0.1)).double().mean()),
        "outlier": float(((err > 0.3) | (rel > 0.1)).double().mean()),
        "outlier_1m": float((err > 1.0).double().mean()),
    }
    for t in thresholds:
        out[f"outlier@{t:g}"] = float((err > t).double().mean())
    out["count"] = n
    return out
