"""The causal MeteorNet-seg (``MeteorNetSeg(causal=True)``): every layer samples each frame on
its own and groups past frames only, so a frame's levels are computed once, when it arrives
(:class:`meteornet.stream.Stream` reuses them). See :class:`~meteornet.models.segmentation.MeteorNetSeg`."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from .. import ops
from ..nn.sequence import frame_index, valid_first
from ..nn.set_abstraction import SampledSet


def check_history(history: Sequence[int] | None, npoints: Sequence[int], num_frames: int) -> tuple[int, ...]:
    """The per-layer reach of a causal network (default ``(T - 1, 0, .., 0)``), checked."""
    L = len(npoints)
    history = (num_frames - 1,) + (0,) * (L - 1) if history is None else tuple(history)
    if len(history) != L or any(isinstance(h, bool) or not isinstance(h, int) or h < 0 for h in history):
        raise ValueError(f"history needs one non-negative integer per level ({L}), got {history!r}")
    if sum(history) > num_frames - 1:
        raise ValueError(f"history {list(history)} reaches {sum(history)} frames back, more than a window of "
                         f"{num_frames} frames holds (sum(history) <= T - 1 = {num_frames - 1})")
    if min(npoints) // num_frames < 1:
        raise ValueError(f"causal=True samples npoints // T centres per frame in every layer: npoints "
                         f"{list(npoints)} has a level with fewer than the {num_frames} frames")
    return history


def _layer_on_slots(layer, own_xyz: Tensor, own_len: Tensor | None, slots_xyz: Tensor, slots_feat: Tensor | None,
                    slot_len: Tensor | None):
    """One causal layer for ``B'`` frames at once: each frame's centres sampled in its own points
    (``own_xyz (B', n, 3)``, ``own_len (B',)`` or None) and grouped among its candidate slots
    ``slots_xyz (B', S, n, 3)`` (oldest first, the frame itself last; ``slot_len (B', S)`` valid
    points per slot, 0 for a slot before the window, or None: every slot full), packed valid first.
    The neighbours' time is the slot index, the centres' ``S - 1``: offsets ``t' - t <= 0``."""
    Bp, S, n, _ = slots_xyz.shape
    dev = slots_xyz.device
    centres = ops.farthest_point_sample(own_xyz, layer.npoint, lengths=own_len, start=layer.fps_start, allow_repeat=True)
    time = frame_index(Bp, S, n, dev)
    xyz, feats = slots_xyz.reshape(Bp, S * n, 3), None if slots_feat is None else slots_feat.reshape(Bp, S * n, -1)
    total = None
    if slot_len is not None:
        valid = (torch.arange(n, device=dev).view(1, 1, n) < slot_len.unsqueeze(-1)).reshape(Bp, S * n)
        order = valid_first(valid)
        pick = lambda x: torch.gather(x, 1, order.view(Bp, -1, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:]))  # noqa: E731
        xyz, time, feats = pick(xyz), pick(time), None if feats is None else pick(feats)
        centres = centres + slot_len[:, :-1].sum(-1, keepdim=True)
        total = slot_len.sum(-1)
    else:
        centres = centres + (S - 1) * n
    return layer(xyz, time, feats, lengths=total, centres=centres)


def _zero_padding(logits: Tensor, lengths: Tensor | None) -> Tensor:
    """``logits (B', N, C)`` with the points at or past ``lengths (B',)`` set to zero."""
    if lengths is None:
        return logits
    valid = torch.arange(logits.shape[1], device=logits.device).view(1, -1) < lengths.view(-1, 1)
    return logits * valid.unsqueeze(-1).to(logits.dtype)


class CausalSegMixin:
    """The causal network's per-frame forward (``self.layers``, ``self.decoder``, ``self.history``)."""

    def causal_levels(self, points: Tensor, features: Tensor | None = None, lengths: Tensor | None = None,
                      past: Sequence[list[SampledSet]] = ()) -> list[SampledSet]:
        """``causal=True``: the levels of one frame, ``points (B, N, 3)``, ``features (B, N,
        C)``, ``lengths (B,)``, from the levels of the frames before it (``past``: what this
        method returned for them, oldest first; the last ``max(history)`` are used). Returns
        ``[level 0 (the input), level 1, .., level L]``; a frame with fewer valid points than
        its centres repeats some."""
        B, N, _ = points.shape
        time0 = torch.zeros((B, N), dtype=torch.long, device=points.device)
        levels = [SampledSet(points, time0, features, lengths)]  # level 0 keeps its lengths in idx
        for i, layer in enumerate(self.layers):
            h = min(self.history[i], len(past))
            srcs = [p[i] for p in past[len(past) - h:]] + [levels[i]]
            slot_len = None
            if i == 0 and any(sv.idx is not None for sv in srcs):  # ragged frames
                slot_len = torch.stack([sv.idx if sv.idx is not None else torch.full((B,), N, device=points.device)
                                        for sv in srcs], 1)
            feats = None if srcs[0].features is None else torch.stack([sv.features for sv in srcs], 1)
            out = _layer_on_slots(layer, levels[i].xyz, levels[i].idx if i == 0 else None,
                                  torch.stack([sv.xyz for sv in srcs], 1), feats, slot_len)
            levels.append(SampledSet(out.xyz, torch.zeros_like(out.time), out.features, None))
        return levels

    def decode_levels(self, levels: list[SampledSet]) -> Tensor:
        """``causal=True``: one frame's logits ``(B, N, classes)`` from its levels
        (:meth:`causal_levels`); padded points get zeros."""
        x = levels[0]
        return _zero_padding(self.decoder(x.xyz, x.features, levels[1:], None), x.idx)

    def _causal_forward(self, points: Tensor, features: Tensor | None, lengths: Tensor | None) -> Tensor:
        """All frames of a batch at once, each layer one call over ``B * T`` candidate sets (frame
        t's: frames t - history .. t that the window holds, valid points first): the same
        outputs as :meth:`causal_levels` frame by frame, and BatchNorm's training statistics are
        those of all frames together, as its running statistics are (normalised frame by frame
        in training, a network's frames with and without history would meet running statistics
        of their mixture at evaluation)."""
        B, T, N, _ = points.shape
        dev = points.device
        xyz, feats, lens = points, features, lengths  # level i of every frame: (B, T, n, .), lens (B, T) or None
        levels = []
        for i, layer in enumerate(self.layers):
            h, n = self.history[i], xyz.shape[2]
            frame = torch.arange(T, device=dev).view(T, 1) - h + torch.arange(h + 1, device=dev).view(1, h + 1)
            have = (frame >= 0).view(1, T, h + 1)  # slot s of frame t holds frame t - h + s
            frame = frame.clamp(min=0)
            slot_len = None
            if lens is not None or h > 0:
                slot_len = (lens[:, frame] if lens is not None else torch.full((B, T, h + 1), n, device=dev)) * have
                slot_len = slot_len.reshape(B * T, h + 1)
            out = _layer_on_slots(layer, xyz.reshape(B * T, n, 3), None if lens is None else lens.reshape(B * T),
                                  xyz[:, frame].reshape(B * T, h + 1, n, 3),
                                  None if feats is None else feats[:, frame].reshape(B * T, h + 1, n, -1), slot_len)
            k = out.xyz.shape[1]
            xyz, feats, lens = out.xyz.view(B, T, k, 3), out.features.view(B, T, k, -1), None
            levels.append(SampledSet(out.xyz, None, out.features, None))
        logits = self.decoder(points.reshape(B * T, N, 3), None if features is None else features.reshape(B * T, N, -1),
                              levels, None)
        return _zero_padding(logits, None if lengths is None else lengths.reshape(B * T)).view(B, T, N, -1)
