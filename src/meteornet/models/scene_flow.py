"""Scene flow: MeteorNet-flow (late fusion, Meteor-rel) and FlowNet3D (two frames).

Frame order: the input frames ``0..T-1`` are in time order; the flow is estimated for the
points of the *reference* frame ``T-2`` towards the last frame ``T-1`` (for T = 2 this is
FlowNet3D's frame 1 -> frame 2). Earlier frames ``0..T-3`` are the past that MeteorNet
adds. With ``reference="last"`` the reference is the last frame ``T-1`` and the flow is
that of its points towards frame ``T-2``: the convention for sequences given in reversed
time (MeteorNet's KITTI files hold a scene-flow pair and the two frames *after* it; read
newest first, those are the pair's past, see :class:`meteornet.data.real.scene_flow_files.KITTIMultiFrame`).

MeteorNet-flow was never released by its authors; this design follows the paper's text
(Sec. 3.3, supplementary "MeteorNet-flow Architecture") and FlowNet3D's layers:

1. per-frame set abstraction with shared weights (SA 1024 / r 0.5 / ns 16 / [32,32,64],
   SA 256 / r 1.0 / ns 16 / [64,64,128]), on every frame;
2. one Meteor-rel module over the level-2 points of all frames, whose centres are the
   level-2 points of the reference frame (no FPS: "only the points in frame T are
   selected"), nsample 64 and MLP [128,128,128] as FlowNet3D's flow embedding; direct
   grouping with a radius per |dt| (default 10 m for every offset, i.e. the 64 nearest, as
   FlowNet3D's kNN embedding), or chained-flow grouping given the positions of the points
   in every frame (``positions`` or ``backward_flow``);
3. FlowNet3D's tail on the reference frame: SA 64 / r 2 / ns 8 / [128,128,256], SA 16 /
   r 4 / ns 8 / [256,256,512], set upconvs over the 8 nearest coarse points (the original's
   ``knn=True``; ``upconv_knn=False``: radii 2.4, 1.2, 0.6) with skips, feature propagation
   [256,256], then FC 128 -> 3.

The SA radii (``sa_radius``, default FlowNet3D's 0.5 / 1 / 2 / 4 m, chosen for
FlyingThings3D at 2048 points) should fit the data's spacing: :mod:`meteornet.data.pipeline.flow_stats`
measures it and states the rule the generated presets follow. ``width`` multiplies every MLP
width (1 = the paper's).

FlowNet3D is the same network with T = 2 and its flow embedding (kNN 64 in frame 2 of
``[x2_j - x1_i, f2_j, f1_i]``) in place of step 2.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .. import ops
from ..nn import (
    FeaturePropagation,
    FlowEmbedding,
    MeteorModule,
    SetAbstraction,
    SetUpConv,
    SharedMLP,
)
from ..ops._validate import check_float, trusted_inputs
from ..nn.set_abstraction import SampledSet
from .common import check_sequence, param_dtype, radius_list
from .registry import register_model


class SceneFlowNet(nn.Module):
    """Shapes: points ``(B, T, N, 3)``, features ``(B, T, N, C)`` or None ->
    flow ``(B, N, 3)`` for the points of frame ``T - 2`` (``reference="last"``: frame ``T - 1``,
    towards frame ``T - 2``). See the module docstring."""

    def __init__(
        self,
        num_frames: int,
        in_channels: int,
        fusion: str,
        grouping: str,
        radius: Sequence[float],
        nsample: int,
        embed_mlp: Sequence[int],
        time_encoding: str,
        mode: str,
        fps_start: str,
        npoints: Sequence[int] = (1024, 256, 64, 16),
        sa_radius: Sequence[float] = (0.5, 1.0, 2.0, 4.0),
        upconv_knn: bool = True,
        width: float = 1.0,
        reference: str = "second_last",
    ) -> None:
        super().__init__()
        if reference not in ("second_last", "last"):
            raise ValueError(f"reference must be 'second_last' (flow of frame T-2 to T-1) or 'last' (flow of frame "
                             f"T-1 to T-2, for sequences in reversed time), got {reference!r}")
        self.reference = reference
        if not width > 0:
            raise ValueError(f"width must be > 0 (a multiplier of every layer's width), got {width}")
        if len(npoints) != 4:
            raise ValueError(f"npoints needs 4 entries (SA1..SA4), got {list(npoints)}")
        if len(sa_radius) != 4:
            raise ValueError(f"sa_radius needs 4 entries (SA1..SA4), got {list(sa_radius)}")
        r1, r2, r3, r4 = (float(r) for r in sa_radius)
        if num_frames < 2:
            raise ValueError(f"scene flow needs at least 2 frames, got num_frames={num_frames}")
        if fusion not in ("meteor", "flow_embedding"):
            raise ValueError(f"fusion must be 'meteor' or 'flow_embedding', got {fusion!r}")
        if fusion == "flow_embedding" and num_frames != 2:
            raise ValueError("the FlowNet3D flow embedding takes exactly 2 frames")
        if grouping not in ("direct", "chained"):
            raise ValueError(f"grouping must be 'direct' or 'chained', got {grouping!r}")
        self.num_frames, self.in_channels, self.fusion, self.grouping = num_frames, in_channels, fusion, grouping
        kw = dict(mode=mode, fps_start=fps_start)

        def w(*widths: int) -> tuple[int, ...]:  # the paper's widths x ``width``
            return tuple(max(1, round(c * width)) for c in widths)

        self.sa1 = SetAbstraction(npoints[0], r1, 16, in_channels, w(32, 32, 64), **kw)
        self.sa2 = SetAbstraction(npoints[1], r2, 16, self.sa1.out_channels, w(64, 64, 128), **kw)
        c2 = self.sa2.out_channels
        if fusion == "meteor":
            self.embed = MeteorModule(npoints[1], radius_list(radius, num_frames), nsample, c2, w(*embed_mlp),
                                      variant="rel", grouping=grouping, time_encoding=time_encoding, **kw)
        else:
            self.embed = FlowEmbedding(float(radius[0]), nsample, c2, w(*embed_mlp), knn=True)
        e = self.embed.out_channels
        self.sa3 = SetAbstraction(npoints[2], r3, 8, e, w(128, 128, 256), **kw)
        self.sa4 = SetAbstraction(npoints[3], r4, 8, self.sa3.out_channels, w(256, 256, 512), **kw)
        # the original's up-conv radii are 1.2x the fine level's SA radius (2.4, 1.2, 0.6); they
        # matter only with upconv_knn=False (the original calls set_upconv_module with knn=True)
        up = dict(knn=upconv_knn)
        self.up3 = SetUpConv(1.2 * r3, 8, self.sa4.out_channels, self.sa3.out_channels, (), w(256, 256), **up)
        self.up2 = SetUpConv(1.2 * r2, 8, self.up3.out_channels, c2 + e, w(128, 128, 256), w(256), **up)
        self.up1 = SetUpConv(1.2 * r1, 8, self.up2.out_channels, self.sa1.out_channels, w(128, 128, 256), w(256), **up)
        self.fp0 = FeaturePropagation(self.up1.out_channels + in_channels, w(256, 256))
        self.head = nn.Sequential(SharedMLP(self.fp0.out_channels, w(128)), nn.Linear(w(128)[0], 3))

    def forward(
        self,
        points: Tensor,
        features: Tensor | None = None,
        *,
        positions: Tensor | None = None,
        backward_flow: Tensor | None = None,
    ) -> Tensor:
        B, T, N = check_sequence(type(self).__name__, points, features, self.in_channels, self.num_frames,
                                 param_dtype(self))
        if positions is not None:
            check_float("positions", positions, shape=(B, T, N, T, 3))
        if backward_flow is not None:
            check_float("backward_flow", backward_flow, shape=(B, T, N, 3))
        with trusted_inputs():  # validated above: the layers skip their NaN scans
            f0 = None if features is None else features.reshape(B * T, N, -1)
            l1, l2 = self.frame_levels(points.reshape(B * T, N, 3), f0)
            return self.fuse(points, features, l1, l2, positions=positions, backward_flow=backward_flow)

    def frame_levels(self, xyz: Tensor, features: Tensor | None) -> tuple[SampledSet, SampledSet]:
        """The per-frame part of the network: SA1 and SA2 of frames ``xyz (F, N, 3)`` (every
        frame alone, shared weights). A frame's levels depend on that frame only, so a
        stream computes them once per frame (:mod:`meteornet.stream`)."""
        l1 = self.sa1(xyz, features)  # (F, 1024, ...)
        return l1, self.sa2(l1.xyz, l1.features)  # (F, 256, ...)

    def fuse(self, points: Tensor, features: Tensor | None, l1: SampledSet, l2: SampledSet, *,
             positions: Tensor | None = None, backward_flow: Tensor | None = None) -> Tensor:
        """The rest of the network from the frames' levels (``frame_levels`` of the ``B * T``
        frames, batch-major): the fusion of the frames, then the reference frame's layers."""
        B, T, N = points.shape[:3]
        with trusted_inputs():
            ref = self.reference_index(T)
            M = l2.xyz.shape[1]
            x2 = l2.xyz.view(B, T, M, 3)
            f2 = l2.features.view(B, T, M, -1)
            if self.fusion == "flow_embedding":
                o = 1 - ref  # the frame the reference's points move towards
                emb = self.embed(x2[:, ref], x2[:, o], f2[:, ref], f2[:, o])  # (B, M, e)
            else:
                time = torch.arange(T, device=points.device).view(T, 1).expand(T, M).reshape(1, T * M).expand(B, T * M)
                pos = None
                if self.grouping == "chained":
                    pos = self._level2_positions(points, positions, backward_flow, l1.idx, l2.idx, B, T, N, M)
                centres = (torch.arange(M, device=points.device) + ref * M).expand(B, M)
                emb = self.embed(x2.reshape(B, T * M, 3), time, f2.reshape(B, T * M, -1), positions=pos, centres=centres).features
            x1_ref = l1.xyz.view(B, T, -1, 3)[:, ref]
            f1_ref = l1.features.view(B, T, l1.xyz.shape[1], -1)[:, ref]
            l3 = self.sa3(x2[:, ref], emb)
            l4 = self.sa4(l3.xyz, l3.features)
            u3 = self.up3(l3.xyz, l4.xyz, l3.features, l4.features)
            u2 = self.up2(x2[:, ref], l3.xyz, torch.cat([f2[:, ref], emb], dim=-1), u3)
            u1 = self.up1(x1_ref, x2[:, ref], f1_ref, u2)
            skip0 = None if features is None else features[:, ref]
            u0 = self.fp0(points[:, ref], x1_ref, skip0, u1)
            return self.head(u0)

    def reference_index(self, num_frames: int) -> int:
        """The index of the frame whose points' flow is estimated."""
        return num_frames - (1 if self.reference == "last" else 2)

    @staticmethod
    def _level2_positions(points, positions, backward_flow, idx1, idx2, B, T, N, M):
        """Every level-2 point's position in every frame, from the input points' positions."""
        raw = torch.gather(idx1, 1, idx2)  # (B*T, M) level-2 -> input point index within its frame
        if positions is None:
            if backward_flow is None:
                raise ValueError("grouping='chained' needs positions (B, T, N, T, 3) or backward_flow (B, T, N, 3)")
            # only the level-2 points' positions are needed: chain those alone
            flat = raw.view(B, T, M) + N * torch.arange(T, device=raw.device).view(1, T, 1)
            return ops.chain_flow_at(points, backward_flow, flat.reshape(B, T * M))
        check_float("positions", positions, shape=(B, T, N, T, 3))
        pos = positions.reshape(B * T, N, T * 3)
        return ops.gather(pos, raw).view(B, T * M, T, 3)


@register_model(task="flow")
def meteornet_flow(
    num_frames: int = 3,
    in_channels: int = 3,
    grouping: str = "direct",
    radius: tuple = (10.0, 10.0, 10.0, 10.0),
    nsample: int = 64,
    embed_mlp: tuple = (128, 128, 128),
    npoints: tuple = (1024, 256, 64, 16),
    sa_radius: tuple = (0.5, 1.0, 2.0, 4.0),
    upconv_knn: bool = True,
    width: float = 1.0,
    time_encoding: str = "relative",
    mode: str = "nearest",
    fps_start: str = "lexmin",
    reference: str = "second_last",
) -> SceneFlowNet:
    """MeteorNet-flow (late fusion): see :mod:`meteornet.models.scene_flow`."""
    return SceneFlowNet(num_frames, in_channels, "meteor", grouping, radius, nsample, embed_mlp, time_encoding, mode,
                        fps_start, npoints, sa_radius, upconv_knn, width, reference)


@register_model(task="flow", frames=2)
def flownet3d(
    in_channels: int = 3,
    radius: tuple = (10.0,),
    nsample: int = 64,
    embed_mlp: tuple = (128, 128, 128),
    npoints: tuple = (1024, 256, 64, 16),
    sa_radius: tuple = (0.5, 1.0, 2.0, 4.0),
    upconv_knn: bool = True,
    width: float = 1.0,
    mode: str = "nearest",
    fps_start: str = "lexmin",
    reference: str = "second_last",
) -> SceneFlowNet:
    """FlowNet3D (Liu, Qi, Guibas, CVPR 2019), two frames (``reference="last"``: the flow of
    frame 1's points towards frame 0)."""
    return SceneFlowNet(2, in_channels, "flow_embedding", "direct", radius, nsample, embed_mlp, "relative", mode,
                        fps_start, npoints, sa_radius, upconv_knn, width, reference)
