"""Sequence classification: MeteorNet-cls (early fusion) and the one-frame PointNet++."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from ..nn import MeteorModule, SetAbstraction, flatten_frames
from ..ops._validate import trusted_inputs
from .common import (
    FIDELITIES,
    RELEASED_BN_EPS,
    ClassifierHead,
    SetAbstractionStack,
    check_sequence,
    param_dtype,
    radius_list,
    resolve_rules,
    time_channel,
)
from .registry import register_model


class MeteorNetCls(nn.Module):
    """MeteorNet-cls (paper Sec. 5.1 and supplementary): three Meteor-ind modules with
    direct grouping on the points of all frames (early fusion), a fourth that pools the
    sequence to one global feature, and ``FC(512) -> dropout -> FC(num_classes)``.

    ``head="flatten"`` reproduces the original code instead, which skips the global
    layer and flattens the ``npoints[-1]`` layer-3 features into the FC layer; that head
    depends on the order of the sampled centres and is not order-invariant.
    ``fidelity="original"`` builds the released network exactly (see :func:`meteornet_cls`).

    Shapes: points ``(B, T, N, 3)``, features ``(B, T, N, C)`` or None, lengths
    ``(B, T)`` -> logits ``(B, num_classes)``.
    """

    def __init__(
        self,
        num_classes: int,
        num_frames: int,
        in_channels: int,
        npoints: Sequence[int],
        nsample: int,
        radius: Sequence[float],
        radius_scale: Sequence[float],
        mlps: Sequence[Sequence[int]],
        head: str,
        dropout: float,
        time_encoding: str,
        mode: str,
        fps_start: str,
        fidelity: str = "package",
    ) -> None:
        super().__init__()
        if head not in ("global", "flatten"):
            raise ValueError(f"head must be 'global' or 'flatten', got {head!r}")
        if fidelity not in FIDELITIES:
            raise ValueError(f"fidelity must be 'package' or 'original', got {fidelity!r}")
        if len(mlps) != len(npoints) + 1 or len(radius_scale) != len(npoints):
            raise ValueError("MeteorNetCls needs one mlp per layer plus the global one, and one radius_scale per layer")
        self.num_frames, self.in_channels, self.head_kind, self.fidelity = num_frames, in_channels, head, fidelity
        original = fidelity == "original"
        # the released network: biases before BatchNorm, its epsilon, and the frame index also
        # among the input features (the original's l0_points = [features, t])
        style = {"mlp_bias": True, "bn_eps": RELEASED_BN_EPS} if original else {}
        radii = radius_list(radius, num_frames)
        layers, c = [], in_channels + original
        for npoint, scale, mlp in zip(npoints, radius_scale, mlps):
            layers.append(
                MeteorModule(npoint, [r * scale for r in radii], nsample, c, mlp,
                             time_encoding=time_encoding, mode=mode, fps_start=fps_start, **style)
            )
            c = layers[-1].out_channels
        self.layers = nn.ModuleList(layers)
        head_style = {"bias": True, "eps": RELEASED_BN_EPS} if original else {}
        if head == "global":
            self.pool = MeteorModule(None, None, None, c, mlps[-1], time_encoding=time_encoding, **style)
            self.head = ClassifierHead(self.pool.out_channels, num_classes, dropout=dropout, **head_style)
        else:
            self.pool = None
            self.head = ClassifierHead(npoints[-1] * c, num_classes, dropout=dropout, **head_style)

    def forward(self, points: Tensor, features: Tensor | None = None, lengths: Tensor | None = None) -> Tensor:
        check_sequence("MeteorNetCls", points, features, self.in_channels, self.num_frames, param_dtype(self))
        with trusted_inputs():  # validated above: the layers skip their NaN scans
            flat = flatten_frames(points, features, lengths)
            xyz, time, feats, n = flat.xyz, flat.time, flat.features, flat.lengths
            if self.fidelity == "original":
                t = time_channel(time, xyz.dtype)
                feats = t if feats is None else torch.cat([feats, t], dim=-1)
            for layer in self.layers:
                out = layer(xyz, time, feats, lengths=n)
                xyz, time, feats, n = out.xyz, out.time, out.features, None
            if self.pool is not None:
                feats = self.pool(xyz, time, feats).features  # (B, 1, C)
            return self.head(feats.flatten(1))


class PointNet2Cls(nn.Module):
    """PointNet++ (single-scale) on one frame, with the widths and head of MeteorNet-cls
    (the paper's one-frame baseline). Shapes: points ``(B, 1, N, 3)`` -> ``(B, num_classes)``."""

    def __init__(
        self,
        num_classes: int,
        in_channels: int,
        npoints: Sequence[int],
        nsample: int,
        radius: Sequence[float],
        mlps: Sequence[Sequence[int]],
        dropout: float,
        mode: str,
        fps_start: str,
    ) -> None:
        super().__init__()
        self.in_channels, self.num_frames = in_channels, 1  # one frame: the paper's baseline
        self.encoder = SetAbstractionStack(in_channels, npoints, nsample, radius, mlps, mode, fps_start)
        self.pool = SetAbstraction(None, None, None, self.encoder.out_channels[-1], mlps[-1])
        self.head = ClassifierHead(self.pool.out_channels, num_classes, dropout=dropout)

    def forward(self, points: Tensor, features: Tensor | None = None, lengths: Tensor | None = None) -> Tensor:
        check_sequence("PointNet2Cls", points, features, self.in_channels, 1, param_dtype(self))
        with trusted_inputs():  # validated above: the layers skip their NaN scans
            last = self.encoder(points[:, 0], None if features is None else features[:, 0], lengths)[-1]
            return self.head(self.pool(last.xyz, last.features).features.flatten(1))


_CLS_MLPS = ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 512, 1024))


@register_model(task="cls")
def meteornet_cls(
    num_classes: int = 20,
    num_frames: int = 4,
    in_channels: int = 0,
    npoints: tuple = (1024, 512, 128),
    nsample: int = 32,
    radius: tuple | None = None,
    radius_scale: tuple = (1.0, 2.0, 4.0),
    mlps: tuple = _CLS_MLPS,
    head: str | None = None,
    dropout: float = 0.5,
    time_encoding: str | None = None,
    mode: str | None = None,
    fps_start: str | None = None,
    fidelity: str = "package",
) -> MeteorNetCls:
    """MeteorNet-cls for MSRAction3D: radius ``linspace(0.5, 0.6, T)`` per |dt| (units of
    depth / 300), x2 and x4 in layers 2-3; npoint 1024/512/128, nsample 32.

    ``fidelity="package"``: head ``global``, time ``relative``, ball query ``nearest``, FPS
    from the ``lexmin`` point. ``fidelity="original"``: exactly the released network
    (``action_cls/model_cls_direct.py``): the flatten head, absolute time (also among the
    input features), the ``first`` rules, biases before BatchNorm and its epsilon 1e-3
    (docs/models.md); the options left unset follow the fidelity."""
    rules = resolve_rules("meteornet_cls", fidelity,
                          {"head": head, "time_encoding": time_encoding, "mode": mode, "fps_start": fps_start},
                          {"head": "global", "time_encoding": "relative", "mode": "nearest", "fps_start": "lexmin"},
                          {"head": "flatten", "time_encoding": "absolute", "mode": "first", "fps_start": "first"})
    if radius is None:
        radius = tuple(float(r) for r in np.linspace(0.5, 0.6, num_frames))
    return MeteorNetCls(num_classes, num_frames, in_channels, npoints, nsample, radius, radius_scale, mlps,
                        rules["head"], dropout, rules["time_encoding"], rules["mode"], rules["fps_start"], fidelity)


@register_model(task="cls", frames=1)
def pointnet2_cls(
    num_classes: int = 20,
    in_channels: int = 0,
    npoints: tuple = (1024, 512, 128),
    nsample: int = 32,
    radius: tuple = (0.5, 1.0, 2.0),
    mlps: tuple = _CLS_MLPS,
    dropout: float = 0.5,
    mode: str = "nearest",
    fps_start: str = "lexmin",
) -> PointNet2Cls:
    """One-frame PointNet++ with MeteorNet-cls's widths and its first-frame radii."""
    return PointNet2Cls(num_classes, in_channels, npoints, nsample, radius, mlps, dropout, mode, fps_start)
