"""Point spatio-temporal convolution (PSTConv; Fan, Yu, Ding, Yang, Kankanhalli, ICLR 2021), on
:mod:`meteornet.ops`.

A spatial convolution in every frame of a temporal kernel, then a temporal one across them. The
anchor frames, anchors and neighbourhoods are P4DConv's (:func:`meteornet.nn.p4d.group_tubes`:
temporal padding, FPS of ``N // spatial_stride`` anchors in every anchor frame, a ball query in
each of the kernel's frames). In frame ``t + o`` a neighbour's 3-D displacement from the anchor
goes through ``spatial_conv_d`` (``3 -> mid``), its feature through ``spatial_conv_f``
(``C -> mid``), combined by addition or multiplication and pooled over the neighbours (max, sum
or avg); the kernel's ``K`` pooled features are concatenated (``K x mid``), batch-normalised,
passed through a ReLU and the temporal convolution ``Linear(K x mid -> out)``.

Released code: hehefan/Point-Spatio-Temporal-Convolution ``modules/pst_convolutions.py``.
``fidelity="original"`` selects as its CUDA kernels do (FPS from index 0, the first
``nsample`` in the ball, free slots repeating the first found, an empty ball read as point 0) and,
in training, normalises each anchor frame's batch on its own as its loop over anchor frames does;
the default ``"package"`` is P4DConv's (lexicographic FPS start, the nearest neighbours, only
found neighbours pooled, an empty ball a zero feature) and normalises all anchor frames together.
Both initialise the spatial convolutions as released (uniform within ``1 / sqrt(C + 3)``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .p4d import PADDING_MODES, _pool, anchor_frames, check_tube_options, group_tubes

AGGREGATIONS = ("addition", "multiplication")
SPATIAL_POOLINGS = {"max": "max", "sum": "sum", "avg": "mean"}


class PSTConv(nn.Module):
    """Args: ``in_channels`` (0: none), ``mid_channels``, ``out_channels``; ``radius``,
    ``nsample`` (the spatial kernel); ``temporal_kernel_size`` (odd), ``spatial_stride``,
    ``temporal_stride``, ``temporal_padding (before, after)``, ``padding_mode`` (``"zeros"`` as
    released, or ``"replicate"``); ``aggregation`` (``"addition"`` / ``"multiplication"``),
    ``spatial_pooling`` (``"max"`` / ``"sum"`` / ``"avg"``); ``bias``, ``batch_norm``; ``fidelity``.
    ``forward(points (B, L, N, 3), features (B, L, N, C) | None) -> (anchors (B, L', M, 3),
    features (B, L', M, out_channels))``."""

    def __init__(self, in_channels: int, mid_channels: int, out_channels: int, radius: float, nsample: int,
                 temporal_kernel_size: int, spatial_stride: int = 1, temporal_stride: int = 1,
                 temporal_padding: tuple = (0, 0), padding_mode: str = "zeros", aggregation: str = "addition",
                 spatial_pooling: str = "max", bias: bool = False, batch_norm: bool = True,
                 fidelity: str = "package") -> None:
        super().__init__()
        check_tube_options(temporal_kernel_size, temporal_stride, spatial_stride, nsample, radius, temporal_padding,
                           padding_mode=(padding_mode, PADDING_MODES), aggregation=(aggregation, AGGREGATIONS),
                           spatial_pooling=(spatial_pooling, tuple(SPATIAL_POOLINGS)),
                           fidelity=(fidelity, ("package", "original")))
        self.in_channels, self.mid_channels, self.out_channels = int(in_channels), int(mid_channels), int(out_channels)
        self.radius, self.nsample, self.spatial_stride = float(radius), int(nsample), int(spatial_stride)
        self.kernel, self.stride = int(temporal_kernel_size), int(temporal_stride)
        self.padding, self.padding_mode = tuple(int(p) for p in temporal_padding), padding_mode
        self.aggregation, self.spatial_pooling, self.fidelity = aggregation, spatial_pooling, fidelity
        bound = 1 / math.sqrt(in_channels + 3)  # the released kaiming_uniform over C + 3 inputs, and its bias
        self.spatial_conv_d = nn.Linear(3, mid_channels, bias=bias)
        self.spatial_conv_f = nn.Linear(in_channels, mid_channels, bias=bias) if in_channels else None
        with torch.no_grad():
            for lin in filter(None, (self.spatial_conv_d, self.spatial_conv_f)):
                lin.weight.uniform_(-bound, bound)
                if lin.bias is not None:
                    lin.bias.uniform_(-bound, bound)
        self.batch_norm = nn.BatchNorm1d(self.kernel * mid_channels) if batch_norm else None
        self.temporal = nn.Linear(self.kernel * mid_channels, out_channels, bias=bias)

    def output_frames(self, num_frames: int) -> int:
        """Anchor frames of ``num_frames`` input frames. As released, a length that the kernel,
        stride and padding do not tile is refused only when the kernel and the stride are both
        above 1 (else the last frames are simply not anchors)."""
        return anchor_frames(self, num_frames, strict=False)

    def forward(self, points: Tensor, features: Tensor | None = None) -> tuple[Tensor, Tensor]:
        tube = group_tubes(self, points, features)
        B, A, K, M = tube.shape
        h = self.spatial_conv_d(tube.displacement)  # (B, A, K, M, ns, mid)
        if self.spatial_conv_f is not None:
            f = self.spatial_conv_f(tube.features)
            h = h + f if self.aggregation == "addition" else h * f
        h = _pool(h, tube.slot_mask, SPATIAL_POOLINGS[self.spatial_pooling], dim=4)  # (B, A, K, M, mid)
        h = h.permute(0, 1, 3, 2, 4).reshape(B, A, M, K * self.mid_channels)  # frame-major, as torch.cat(dim=1)
        if self.batch_norm is not None:
            if self.training and self.fidelity == "original":  # one batch per anchor frame, as the released loop
                h = torch.stack([self.batch_norm(h[:, a].reshape(B * M, -1)).reshape(B, M, -1) for a in range(A)], 1)
            else:
                h = self.batch_norm(h.reshape(-1, h.shape[-1])).reshape(h.shape)
        return tube.anchors, self.temporal(torch.relu(h))
