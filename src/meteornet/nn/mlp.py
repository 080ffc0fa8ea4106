"""Shared MLPs on channels-last tensors."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn


class SharedMLP(nn.Module):
    """The same MLP applied to every row: ``(..., C_in) -> (..., C_out)``.

    Each layer is ``Linear -> BatchNorm -> ReLU`` (the 1x1 convolutions of PointNet++ and
    MeteorNet). With ``bn=True`` the linear layers carry no bias (BatchNorm's shift
    replaces it); statistics are taken over all leading dimensions.

    Args:
        in_channels: ``C_in``.
        widths: output width of every layer; ``C_out = widths[-1]``.
        bn: BatchNorm after every linear layer.
        last_act: apply BatchNorm and ReLU after the last layer too.
    """

    def __init__(self, in_channels: int, widths: Sequence[int], *, bn: bool = True, last_act: bool = True) -> None:
        super().__init__()
        if in_channels < 1 or not widths or any(w < 1 for w in widths):
            raise ValueError(f"SharedMLP needs in_channels >= 1 and positive widths, got {in_channels}, {list(widths)}")
        self.in_channels = int(in_channels)
        self.out_channels = int(widths[-1])
        layers: list[nn.Module] = []
        c = in_channels
        for i, w in enumerate(widths):
            act = last_act or i < len(widths) - 1
            layers.append(nn.Linear(c, w, bias=not (bn and act)))
            if act:
                if bn:
                    layers.append(nn.BatchNorm1d(w))
                layers.append(nn.ReLU(inplace=True))
            c = w
        self.layers = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.in_channels:
            raise ValueError(f"SharedMLP expects {self.in_channels} input channels, got shape {tuple(x.shape)}")
        lead = x.shape[:-1]
        x = x.reshape(-1, self.in_channels)
        if self.training:
            x = self.layers(x)
        else:
            for weight, bias, act in self._folded():
                x = torch.nn.functional.linear(x, weight, bias)
                if act:
                    x = torch.relu_(x)
        return x.reshape(*lead, self.out_channels)

    def _folded(self) -> list[tuple[Tensor, Tensor | None, bool]]:
        """Inference weights with every BatchNorm folded into its linear layer:
        ``W' = W * g / sqrt(v + eps)``, ``b' = beta - m * g / sqrt(v + eps)`` (exact in
        eval mode, where BN is affine). Saves the BN pass over every activation."""
        out: list[tuple[Tensor, Tensor | None, bool]] = []
        mods = list(self.layers)
        i = 0
        while i < len(mods):
            lin = mods[i]
            weight, bias = lin.weight, lin.bias
            i += 1
            if i < len(mods) and isinstance(mods[i], nn.BatchNorm1d):
                bn = mods[i]
                scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
                weight = weight * scale.unsqueeze(1)
                shift = bn.bias - bn.running_mean * scale
                bias = shift if bias is None else shift + bias * scale
                i += 1
            act = i < len(mods) and isinstance(mods[i], nn.ReLU)
            i += act
            out.append((weight, bias, act))
        return out


def masked_max(x: Tensor, mask: Tensor | None, dim: int) -> Tensor:
    """Max over ``dim`` of ``x (..., K, C)`` ignoring entries where ``mask (..., K)`` is
    False; an all-False row gives zeros."""
    if mask is None:
        return x.amax(dim=dim)
    m = mask.unsqueeze(-1)
    out = x.masked_fill(~m, float("-inf")).amax(dim=dim)
    return torch.where(m.any(dim=dim), out, torch.zeros_like(out))
