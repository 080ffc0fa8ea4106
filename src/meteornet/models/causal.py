"""The causal MeteorNet-seg (``MeteorNetSeg(causal=True)``): every layer samples each frame on
its own and groups past frames only, so a frame's levels are computed once, when it arrives
(:class:`meteornet.stream.Stream` reuses them). See :class:`~meteornet.models.segmentation.MeteorNetSeg`."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from .. import ops
from ..nn import flatten_frames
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
            own = levels[i]
            own_len = own.idx if i == 0 else None
            centres = ops.farthest_point_sample(own.xyz, layer.npoint, lengths=own_len, start=layer.fps_start,
                                                allow_repeat=True)
            if i == 0 and any(sv.idx is not None for sv in srcs):  # ragged frames: valid points first
                M = own.xyz.shape[1]
                lens = torch.stack([sv.idx if sv.idx is not None else torch.full((B,), M, device=points.device)
                                    for sv in srcs], 1)
                flat = flatten_frames(torch.stack([sv.xyz for sv in srcs], 1),
                                      None if features is None else torch.stack([sv.features for sv in srcs], 1), lens)
                xyz, time, feats, n = flat.xyz, flat.time, flat.features, flat.lengths
                centres = centres + (lens[:, :-1].sum(1, keepdim=True) if h else 0)
            else:
                k = [sv.xyz.shape[1] for sv in srcs]
                xyz = torch.cat([sv.xyz for sv in srcs], 1)
                time = torch.cat([torch.full((B, m), j, dtype=torch.long, device=points.device) for j, m in enumerate(k)], 1)
                feats = None if srcs[0].features is None else torch.cat([sv.features for sv in srcs], 1)
                n, centres = None, centres + sum(k[:-1])
            out = layer(xyz, time, feats, lengths=n, centres=centres)
            levels.append(SampledSet(out.xyz, torch.zeros_like(out.time), out.features, None))
        return levels

    def decode_levels(self, levels: list[SampledSet]) -> Tensor:
        """``causal=True``: one frame's logits ``(B, N, classes)`` from its levels
        (:meth:`causal_levels`); padded points get zeros."""
        x = levels[0]
        logits = self.decoder(x.xyz, x.features, levels[1:], None)
        if x.idx is not None:
            valid = torch.arange(x.xyz.shape[1], device=x.xyz.device).view(1, -1) < x.idx.view(-1, 1)
            logits = logits * valid.unsqueeze(-1).to(logits.dtype)
        return logits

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
            slot_len = (lens[:, frame] if lens is not None else torch.full((B, T, h + 1), n, device=dev)) * have
            valid = (torch.arange(n, device=dev).view(1, 1, 1, n) < slot_len.unsqueeze(-1)).reshape(B * T, (h + 1) * n)
            order = torch.sort((~valid).to(torch.int8), dim=1, stable=True).indices  # valid first, order kept
            pick = lambda x: torch.gather(x.reshape(B * T, (h + 1) * n, -1), 1,  # noqa: E731
                                          order.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
            cand = pick(xyz[:, frame])
            cfeat = None if feats is None else pick(feats[:, frame])
            ctime = torch.gather(torch.arange(h + 1, device=dev).repeat_interleave(n).expand(B * T, -1), 1, order)
            own_len = None if lens is None else lens.reshape(B * T)
            centres = ops.farthest_point_sample(xyz.reshape(B * T, n, 3), layer.npoint, lengths=own_len,
                                                start=layer.fps_start, allow_repeat=True)
            centres = centres + slot_len[..., :h].sum(-1).reshape(B * T, 1)
            total = slot_len.sum(-1).reshape(B * T)
            padded = lens is not None or h > 0
            out = layer(cand, ctime, cfeat, lengths=total if padded else None, centres=centres)
            k = out.xyz.shape[1]
            xyz, feats, lens = out.xyz.view(B, T, k, 3), out.features.view(B, T, k, -1), None
            levels.append(SampledSet(out.xyz, None, out.features, None))
        x0 = points.reshape(B * T, N, 3)
        logits = self.decoder(x0, None if features is None else features.reshape(B * T, N, -1), levels, None)
        if lengths is not None:
            valid = torch.arange(N, device=dev).view(1, N) < lengths.reshape(B * T, 1)
            logits = logits * valid.unsqueeze(-1).to(logits.dtype)
        return logits.view(B, T, N, -1)
