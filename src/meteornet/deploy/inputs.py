"""The inputs of a deployable network: their names and shapes, random examples, and the module
that takes them by name (:class:`Deployable`)."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def input_names(model: nn.Module) -> list[str]:
    """The tensors an exported ``model`` takes, in order: ``points (B, T, N, 3)``, then
    ``features (B, T, N, C)`` if it has input channels, then ``backward_flow (B, T, N, 3)``
    if it groups by chained flow."""
    names = ["points"]
    if int(getattr(model, "in_channels", 0) or 0):
        names.append("features")
    if getattr(model, "grouping", "direct") == "chained":
        names.append("backward_flow")
    return names


def fixed_points(model: nn.Module) -> int | None:
    """The one number of points per frame ``model`` takes (the toy networks: one particle a
    frame, ``points_per_frame = 1``), or None where any number runs."""
    n = getattr(model, "points_per_frame", None)
    return None if n is None else int(n)


def example_inputs(model: nn.Module, num_points: int, batch: int = 2, seed: int = 0, extent: float = 2.0) -> dict[str, Tensor]:
    """Random inputs of the shapes ``model`` takes (points uniform in a cube of side
    ``extent`` metres, small flows). A network that takes one number of points per frame
    (:func:`fixed_points`) gets that many whatever ``num_points`` says."""
    g = torch.Generator().manual_seed(seed)
    num_points = fixed_points(model) or num_points
    T, C = int(model.num_frames), int(getattr(model, "in_channels", 0) or 0)
    out = {"points": torch.rand(batch, T, num_points, 3, generator=g) * extent}
    if "features" in input_names(model):
        out["features"] = torch.rand(batch, T, num_points, C, generator=g)
    if "backward_flow" in input_names(model):
        out["backward_flow"] = torch.randn(batch, T, num_points, 3, generator=g) * 0.05
    return out


class Deployable(nn.Module):
    """``model`` in eval mode, called with the tensors of :func:`input_names` by name."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model.eval()
        self.names = input_names(model)

    def forward(self, points: Tensor, features: Tensor | None = None, backward_flow: Tensor | None = None) -> Tensor:
        extra = {} if backward_flow is None else {"backward_flow": backward_flow}
        return self.model(points, features, **extra) if features is not None else self.model(points, **extra)


def _check_inputs(model: nn.Module, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
    want = input_names(model)
    if sorted(inputs) != sorted(want):
        raise ValueError(f"{type(model).__name__} takes inputs {', '.join(want)}; got {', '.join(sorted(inputs)) or 'none'}")
    return {k: inputs[k] for k in want}
