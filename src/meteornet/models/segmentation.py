"""Per-point segmentation of every frame: MeteorNet-seg s/m/l and the one-frame PointNet++."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .. import ops
from ..nn import FeaturePropagation, MeteorModule, flatten_frames, unflatten_frames
from ..ops._validate import check_float, check_int_tensor, trusted_inputs
from .causal import CausalSegMixin, check_history
from .common import (
    FIDELITIES,
    RELEASED_BN_EPS,
    SetAbstractionStack,
    check_sequence,
    param_dtype,
    radius_list,
    resolve_rules,
    time_channel,
)
from .registry import register_model


class _Decoder(nn.Module):
    """Feature propagation from the coarsest level back to the input points, with skips,
    then dropout and a per-point linear classifier."""

    def __init__(self, level_channels: Sequence[int], in_skip: int, fp_mlps: Sequence[Sequence[int]], num_classes: int,
                 dropout: float, **style):
        super().__init__()
        # level_channels: channels of levels 1..L; fp i goes from level L-i to level L-i-1
        L = len(level_channels)
        fps, c = [], level_channels[-1]
        for i, mlp in enumerate(fp_mlps):
            skip = level_channels[L - 2 - i] if i < L - 1 else in_skip
            fps.append(FeaturePropagation(c + skip, mlp, **style))
            c = fps[-1].out_channels
        self.fps = nn.ModuleList(fps)
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.classifier = nn.Linear(c, num_classes)

    def forward(self, xyz0: Tensor, skip0: Tensor | None, levels: list, lengths0: Tensor | None) -> Tensor:
        feats = levels[-1].features
        for i, fp in enumerate(self.fps):
            coarse = levels[-1 - i]
            if i < len(levels) - 1:
                fine = levels[-2 - i]
                feats = fp(fine.xyz, coarse.xyz, fine.features, feats)
            else:
                feats = fp(xyz0, coarse.xyz, skip0, feats)
        return self.classifier(self.dropout(feats))


class MeteorNetSeg(CausalSegMixin, nn.Module):
    """MeteorNet-seg (paper Sec. 5.2 and supplementary): four Meteor-ind modules on the
    points of all frames (early fusion), four feature-propagation layers with skips, and
    per-point logits for every point of every frame.

    ``grouping="chained"`` uses chained-flow grouping in the first layer (with
    ``chained_nsample``, default ``32 * T`` as the original code) and direct grouping
    after; it needs every point's position in every frame: pass ``positions (B, T, N, T,
    3)`` or ``backward_flow (B, T, N, 3)`` (chained on the fly by
    :func:`meteornet.ops.chain_flow`). The last skip carries the input features and the
    frame index (``t - (T - 1)``: 0 for the newest frame), as the original's ``l0_points``.

    ``causal=True`` (package fidelity, direct grouping: the variant for streaming): every
    layer samples its centres in each frame on its own (``npoints[l] // T`` per frame, FPS on
    that frame's points of the level below), and a centre of frame ``t`` groups the points of
    frames ``t - history[l] .. t`` only (signed offsets, past frames only, radius ``r(t -
    t')``); the decoder propagates each frame's levels back to that frame's points. A frame's
    levels depend on it and the frames before it, never on later ones; with ``sum(history) <=
    T - 1`` the newest frame's output depends on the window's frames alone, and a stream
    computes each frame's levels once, when it arrives (:meth:`causal_levels`). ``history``
    defaults to ``(T - 1, 0, 0, 0)``: the Meteor module's spatiotemporal grouping in layer 1, as
    the paper's, then per-frame set abstraction.

    ``fidelity="original"`` builds the released network exactly
    (``semantic_seg_synthia/models/model_part_seg_meteor_*.py``): biases before BatchNorm and its
    epsilon 1e-3, the absolute frame index ``t`` among the input features of layer 1 and in
    the last skip (the released loader puts the newest frame first: ``t = 0``), no dropout
    before the classifier; the rules ``time_encoding="absolute"``, ``mode="first"``,
    ``fps_start="first"`` come from the builders (:func:`meteornet_seg_m`).

    Shapes: points ``(B, T, N, 3)``, features ``(B, T, N, C)``, lengths ``(B, T)`` ->
    logits ``(B, T, N, num_classes)`` (zeros at padded points).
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
        fp_mlps: Sequence[Sequence[int]],
        dropout: float,
        grouping: str,
        chained_nsample: int | None,
        time_encoding: str,
        mode: str,
        fps_start: str,
        fidelity: str = "package",
        causal: bool = False,
        history: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        if history is not None and not causal:
            raise ValueError("history is the reach of the causal network's layers: it needs causal=True")
        if causal:
            if grouping != "direct":
                raise ValueError("causal=True samples and groups each frame's centres among past frames: its layers "
                                 "have no chained-flow grouping, use grouping='direct'")
            if fidelity != "package":
                raise ValueError("causal=True is a package variant: the released network samples all frames together "
                                 "(fidelity='original' needs causal=False)")
            if time_encoding != "relative":
                raise ValueError("causal=True feeds each neighbour's offset t' - t (a frame's levels are the same in "
                                 "every window): use time_encoding='relative'")
            history = check_history(history, npoints, num_frames)
        self.causal, self.history = causal, (history if causal else None)
        if fidelity not in FIDELITIES:
            raise ValueError(f"fidelity must be 'package' or 'original', got {fidelity!r}")
        if not (len(npoints) == len(radius_scale) == len(mlps) == len(fp_mlps)):
            lens = {"npoints": len(npoints), "radius_scale": len(radius_scale), "mlps": len(mlps), "fp_mlps": len(fp_mlps)}
            most = max(set(lens.values()), key=list(lens.values()).count)  # the length most of them have
            odd = ", ".join(f"{k} has {v}" for k, v in lens.items() if v != most)
            raise ValueError(f"MeteorNetSeg needs as many npoints, radius_scale, mlps and fp_mlps entries (one per level): "
                             f"{most} entries needed, {odd}")
        if grouping not in ("direct", "chained"):
            raise ValueError(f"grouping must be 'direct' or 'chained', got {grouping!r}")
        self.num_frames, self.in_channels, self.grouping, self.fidelity = num_frames, in_channels, grouping, fidelity
        original = fidelity == "original"
        style = {"mlp_bias": True, "bn_eps": RELEASED_BN_EPS} if original else {}
        radii = radius_list(radius, num_frames)
        layers, c = [], in_channels + original  # the released layer 1 also takes t among its features
        for i, (npoint, scale, mlp) in enumerate(zip(npoints, radius_scale, mlps)):
            chained = grouping == "chained" and i == 0
            ns = (chained_nsample or nsample * num_frames) if chained else nsample
            rs = [r * scale for r in radii]
            if causal:  # one frame's centres, its own and history[i] past frames' points
                npoint, rs = npoint // num_frames, rs[:history[i] + 1]
            layers.append(
                MeteorModule(npoint, rs, ns, c, mlp, grouping="chained" if chained else "direct",
                             time_encoding=time_encoding, mode=mode, fps_start=fps_start, **style)
            )
            c = layers[-1].out_channels
        self.layers = nn.ModuleList(layers)
        # the last skip: the input features and the frame index (causal: the features alone, each
        # frame decoded as the newest of its own past)
        self.decoder = _Decoder([m.out_channels for m in layers], in_channels + (not causal), fp_mlps, num_classes,
                                0.0 if original else dropout, **style)

    def forward(
        self,
        points: Tensor,
        features: Tensor | None = None,
        lengths: Tensor | None = None,
        *,
        positions: Tensor | None = None,
        backward_flow: Tensor | None = None,
    ) -> Tensor:
        B, T, N = check_sequence("MeteorNetSeg", points, features, self.in_channels, self.num_frames, param_dtype(self))
        if self.causal:
            if lengths is not None:
                lengths = check_int_tensor("lengths", lengths, shape=(B, T), low=1, high=N).to(points.device)
            with trusted_inputs():
                return self._causal_forward(points, features, lengths)
        if positions is not None:
            check_float("positions", positions, shape=(B, T, N, T, 3))
        if backward_flow is not None:
            check_float("backward_flow", backward_flow, shape=(B, T, N, 3))
        # the released network: its loader puts the newest frame first; the package's convention
        # (every loader, predict, the metrics) is oldest first, so the frames are turned round
        # here and back at the end: the layers see exactly the released order
        flip = self.fidelity == "original"
        seq, seq_feats, seq_lengths, seq_pos = points, features, lengths, positions
        if flip:
            seq = points.flip(1)
            seq_feats = None if features is None else features.flip(1)
            seq_lengths = None if lengths is None else check_int_tensor("lengths", lengths, shape=(B, T), low=1, high=N).flip(1)
            seq_pos = None if positions is None else positions.flip(1).flip(3)
        with trusted_inputs():  # validated above: the layers skip their NaN scans
            flat = flatten_frames(seq, seq_feats, seq_lengths)
            pos = centres = centre_pos = None
            xyz, time, feats, n = flat.xyz, flat.time, flat.features, flat.lengths
            # the last skip: the input features and the frame index (the released network: t as
            # it is, also among layer 1's features; the package: t - (T - 1), 0 for the newest frame)
            tfeat = time_channel(flat.time if self.fidelity == "original" else flat.time - (T - 1), points.dtype)
            skip0 = tfeat if flat.features is None else torch.cat([flat.features, tfeat], dim=-1)
            if self.fidelity == "original":
                feats = skip0
            if self.grouping == "chained":
                if positions is None:
                    if backward_flow is None:
                        raise ValueError("grouping='chained' needs positions (B, T, N, T, 3) or backward_flow (B, T, N, 3)")
                    # layer 1 needs the positions of its FPS centres only: sample them, chain those alone
                    centres = self.layers[0].sample_centres(xyz, n)
                    orig = centres if flat.order is None else torch.gather(flat.order, 1, centres)
                    if flip:  # flat index t * N + i of the turned frames -> that of the input's
                        orig = (T - 1 - orig // N) * N + orig % N
                    centre_pos = ops.chain_flow_at(points, backward_flow, orig, lengths=lengths)  # the input's frames
                    if flip:
                        centre_pos = centre_pos.flip(2)
                else:
                    pos = seq_pos.reshape(B, T * N, T, 3)
                    if flat.order is not None:
                        pos = torch.gather(pos, 1, flat.order.view(B, -1, 1, 1).expand(-1, -1, T, 3))
            levels = []
            for layer in self.layers:
                out = layer(xyz, time, feats, positions=pos, lengths=n, centres=centres, centre_positions=centre_pos)
                levels.append(out)
                xyz, time, feats, n, pos, centres, centre_pos = out.xyz, out.time, out.features, None, None, None, None
            logits = unflatten_frames(self.decoder(flat.xyz, skip0, levels, flat.lengths), flat, T, N)
            return logits.flip(1) if flip else logits


class PointNet2Seg(nn.Module):
    """PointNet++ segmentation of one frame with MeteorNet-seg's layout (the paper's
    one-frame baseline). Shapes: points ``(B, 1, N, 3)`` -> ``(B, 1, N, num_classes)``."""

    def __init__(
        self,
        num_classes: int,
        in_channels: int,
        npoints: Sequence[int],
        nsample: int,
        radius: Sequence[float],
        mlps: Sequence[Sequence[int]],
        fp_mlps: Sequence[Sequence[int]],
        dropout: float,
        mode: str,
        fps_start: str,
    ) -> None:
        super().__init__()
        self.in_channels, self.num_frames = in_channels, 1  # one frame: the paper's baseline
        self.encoder = SetAbstractionStack(in_channels, npoints, nsample, radius, mlps, mode, fps_start)
        self.decoder = _Decoder(self.encoder.out_channels, in_channels, fp_mlps, num_classes, dropout)

    def forward(self, points: Tensor, features: Tensor | None = None, lengths: Tensor | None = None) -> Tensor:
        B, T, N = check_sequence("PointNet2Seg", points, features, self.in_channels, 1, param_dtype(self))
        with trusted_inputs():  # validated above: the layers skip their NaN scans
            skip0 = None if features is None else features[:, 0]
            levels = self.encoder(points[:, 0], skip0, lengths)
            return self.decoder(points[:, 0], skip0, levels, None).unsqueeze(1)


_SEG_MLPS = {
    "s": ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512)),
    "m": ((32, 32, 128), (64, 64, 256), (128, 128, 512), (256, 256, 1024)),
    "l": ((32, 64, 128), (64, 128, 256), (128, 256, 512), (256, 512, 1024)),
}
_FP_MLPS = ((256, 256), (256, 256), (256, 128), (128, 128))


def _seg(size: str, **kw) -> MeteorNetSeg:
    mlps = kw.pop("mlps") or _SEG_MLPS[size]
    return MeteorNetSeg(mlps=mlps, **kw)


def _seg_builder(size: str):
    def build(
        num_classes: int = 12,
        num_frames: int = 3,
        in_channels: int = 3,
        npoints: tuple = (2048, 512, 128, 64),
        nsample: int = 32,
        radius: tuple = (0.98, 0.99, 1.0),
        radius_scale: tuple = (1.0, 2.0, 4.0, 8.0),
        mlps: tuple | None = None,
        fp_mlps: tuple = _FP_MLPS,
        dropout: float | None = None,
        grouping: str = "direct",
        chained_nsample: int | None = None,
        time_encoding: str | None = None,
        mode: str | None = None,
        fps_start: str | None = None,
        fidelity: str = "package",
        causal: bool = False,
        history: tuple | None = None,
    ) -> MeteorNetSeg:
        rules = resolve_rules(f"meteornet_seg_{size}", fidelity,
                              {"dropout": dropout, "time_encoding": time_encoding, "mode": mode, "fps_start": fps_start},
                              {"dropout": 0.5, "time_encoding": "relative", "mode": "nearest", "fps_start": "lexmin"},
                              {"dropout": 0.0, "time_encoding": "absolute", "mode": "first", "fps_start": "first"})
        return _seg(size, num_classes=num_classes, num_frames=num_frames, in_channels=in_channels, npoints=npoints,
                    nsample=nsample, radius=radius, radius_scale=radius_scale, mlps=mlps, fp_mlps=fp_mlps,
                    grouping=grouping, chained_nsample=chained_nsample, fidelity=fidelity, causal=causal,
                    history=history, **rules)

    build.__name__ = f"meteornet_seg_{size}"
    build.__qualname__ = build.__name__
    build.__doc__ = (
        f"MeteorNet-seg-{size} for Synthia 4D (12 classes, RGB input): npoint 2048/512/128/64, nsample 32, radius "
        f"[0.98, 0.99, 1.0] m per |dt|, x2/x4/x8 after; mlps {list(map(list, _SEG_MLPS[size]))}; FP {list(map(list, _FP_MLPS))}.\n\n"
        "``fidelity='package'``: dropout 0.5 before the classifier, relative time, ball query ``nearest``, FPS from "
        "the ``lexmin`` point. ``fidelity='original'``: exactly the released network (no dropout, absolute time, also "
        "among the input features, the ``first`` rules, biases before BatchNorm, epsilon 1e-3: docs/models.md); the "
        "options left unset follow the fidelity. ``causal=True``: every layer samples each frame on its own and "
        "groups past frames only (exact streaming computes each frame once: docs/streaming.md)."
    )
    return register_model(build, task="seg")


meteornet_seg_s = _seg_builder("s")
meteornet_seg_m = _seg_builder("m")
meteornet_seg_l = _seg_builder("l")


@register_model(task="seg", frames=1)
def pointnet2_seg(
    num_classes: int = 12,
    in_channels: int = 3,
    npoints: tuple = (2048, 512, 128, 64),
    nsample: int = 32,
    radius: tuple = (0.98, 1.96, 3.92, 7.84),
    mlps: tuple = _SEG_MLPS["s"],
    fp_mlps: tuple = _FP_MLPS,
    dropout: float = 0.5,
    mode: str = "nearest",
    fps_start: str = "lexmin",
) -> PointNet2Seg:
    """One-frame PointNet++ with MeteorNet-seg-s's widths (the paper compares both at 0.88M)."""
    return PointNet2Seg(num_classes, in_channels, npoints, nsample, radius, mlps, fp_mlps, dropout, mode, fps_start)
