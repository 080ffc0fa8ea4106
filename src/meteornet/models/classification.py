"""Sequence classification: MeteorNet-cls (early fusion) and the one-frame PointNet++."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from torch import Tensor, nn

from ..nn import MeteorModule, SetAbstraction, flatten_frames
from ..ops._validate import trusted_inputs
from .common import ClassifierHead, SetAbstractionStack, check_sequence, param_dtype, radius_list
from .registry import register_model


class MeteorNetCls(nn.Module):
    """MeteorNet-cls (paper Sec. 5.1 and supplementary): three Meteor-ind modules with
    direct grouping on the points of all frames (early fusion), a fourth that pools the
    sequence to one global feature, and ``FC(512) -> dropout -> FC(num_classes)``.

    ``head="flatten"`` reproduces the original code instead, which skips the global
    layer and flattens the ``npoints[-1]`` layer-3 features into the FC layer; that head
    depends on the order of the sampled centres and is not order-invariant.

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
    ) -> None:
        super().__init__()
        if head not in ("global", "flatten"):
            raise ValueError(f"head must be 'global' or 'flatten', got {head!r}")
        if len(mlps) != len(npoints) + 1 or len(radius_scale) != len(npoints):
            raise ValueError("MeteorNetCls needs one mlp per layer plus the global one, and one radius_scale per layer")
        self.num_frames, self.in_channels, self.head_kind = num_frames, in_channels, head
        radii = radius_list(radius, num_frames)
        layers, c = [], in_channels
        for npoint, scale, mlp in zip(npoints, radius_scale, mlps):
            layers.append(
                MeteorModule(npoint, [r * scale for r in radii], nsample, c, mlp,
                             time_encoding=time_encoding, mode=mode, fps_start=fps_start)
            )
            c = layers[-1].out_channels
        self.layers = nn.ModuleList(layers)
        if head == "global":
            self.pool = MeteorModule(None, None, None, c, mlps[-1], time_encoding=time_encoding)
            self.head = ClassifierHead(self.pool.out_channels, num_classes, dropout=dropout)
        else:
            self.pool = None
            self.head = ClassifierHead(npoints[-1] * c, num_classes, dropout=dropout)

    def forward(self, points: Tensor, features: Tensor | None = None, lengths: Tensor | None = None) -> Tensor:
        check_sequence("MeteorNetCls", points, features, self.in_channels, self.num_frames, param_dtype(self))
        with trusted_inputs():  # validated above: the layers skip their NaN scans
            flat = flatten_frames(points, features, lengths)
            xyz, time, feats, n = flat.xyz, flat.time, flat.features, flat.lengths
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
    head: str = "global",
    dropout: float = 0.5,
    time_encoding: str = "relative",
    mode: str = "nearest",
    fps_start: str = "lexmin",
) -> MeteorNetCls:
    """MeteorNet-cls for MSRAction3D: radius ``linspace(0.5, 0.6, T)`` per |dt| (units of
    depth / 300), x2 and x4 in layers 2-3; npoint 1024/512/128, nsample 32."""
    if radius is None:
        radius = tuple(float(r) for r in np.linspace(0.5, 0.6, num_frames))
    return MeteorNetCls(num_classes, num_frames, in_channels, npoints, nsample, radius, radius_scale, mlps,
                        head, dropout, time_encoding, mode, fps_start)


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
