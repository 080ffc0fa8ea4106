"""Feature propagation (PointNet++) and the FlowNet3D blocks (flow embedding, set upconv)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import ops
from ..ops._validate import check_float, check_positive_int, check_radii
from .mlp import SharedMLP, masked_max


def _known_true(cond) -> bool:
    """``cond`` is a bool in eager mode; a symbolic one while tracing (torch.fx's
    ``statically_known_true``, imported only then: it brings sympy, a second of every start)."""
    if isinstance(cond, bool):
        return cond
    from torch.fx.experimental.symbolic_shapes import statically_known_true

    return statically_known_true(cond)


class FeaturePropagation(nn.Module):
    """PointNet++ feature propagation: interpolate coarse features at the fine points by
    inverse-distance weighting of the ``k`` nearest (k=3, p=2: weights 1/d^2), concatenate
    the fine points' own (skip) features and apply a shared MLP.

    Shapes:
        xyz ``(B, N, 3)`` fine points, xyz_coarse ``(B, M, 3)``, features ``(B, N, C_skip)``
        or None, features_coarse ``(B, M, C)`` -> ``(B, N, mlp[-1])``. ``in_channels`` is
        ``C + C_skip``. A single coarse point (after global pooling) is broadcast.
        ``mlp_bias``, ``bn_eps``: the MLP's (:class:`SharedMLP`: ``bias``, ``eps``).
    """

    def __init__(self, in_channels: int, mlp: Sequence[int], *, k: int = 3, p: float = 2.0, mlp_bias: bool = False,
                 bn_eps: float = 1e-5) -> None:
        super().__init__()
        self.k, self.p = check_positive_int("k", k), p
        self.in_channels = in_channels
        self.mlp = SharedMLP(in_channels, mlp, bias=mlp_bias, eps=bn_eps)
        self.out_channels = self.mlp.out_channels
        self.split_first = True  # project coarse features before interpolating them

    def forward(
        self,
        xyz: Tensor,
        xyz_coarse: Tensor,
        features: Tensor | None,
        features_coarse: Tensor,
        *,
        coarse_lengths: Tensor | None = None,
    ) -> Tensor:
        B, N = xyz.shape[:2]
        M = xyz_coarse.shape[1]
        check_float("features_coarse", features_coarse, shape=(B, M, None))
        k = min(self.k, M) if coarse_lengths is None else min(self.k, int(coarse_lengths.min()))

        def interpolate(values: Tensor) -> Tensor:
            if M == 1:
                return values.expand(B, N, -1)
            return ops.idw_interpolate(xyz, xyz_coarse, values, k, self.p, point_lengths=coarse_lengths)

        Cc, C1 = features_coarse.shape[-1], self.mlp.layers[0].out_features
        # (statically_known_true: a graph traced for a dynamic number of points does not
        # specialise on M < N; both branches give the same values up to rounding)
        if self.split_first and not _known_true(M >= N) and Cc >= C1:
            # the first layer is linear and IDW weights sum to 1: project the M coarse
            # points, then interpolate the projections (N rows fewer to multiply)
            weight, bias = self.mlp.first_linear()
            h = interpolate(F.linear(features_coarse, weight[:, :Cc]))
            if features is not None:
                h = h + F.linear(features, weight[:, Cc:])
            if bias is not None:
                h = h + bias
            return self.mlp.rest(h)
        interp = interpolate(features_coarse)
        x = interp if features is None else torch.cat([interp, features], dim=-1)
        return self.mlp(x)


class FlowEmbedding(nn.Module):
    """FlowNet3D flow embedding: for every point of frame 1, group ``nsample`` points of
    frame 2 and pool ``mlp(x2_j - x1_i, f2_j, f1_i)``.

    Neighbours (the original ``flow_embedding_module``): with ``knn=True`` (FlowNet3D's
    setting) the ``nsample`` nearest points of frame 2; with ``knn=False`` the ``nsample``
    nearest within ``radius``, and every row whose ball holds fewer than ``nsample``
    points takes the ``nsample`` nearest instead (the original's ``tf.where(cnt >
    nsample - 1, idx, idx_knn)``), so no row is ever empty or padded.

    Shapes: xyz1 ``(B, N1, 3)``, xyz2 ``(B, N2, 3)``, f1 ``(B, N1, C)``, f2 ``(B, N2, C)``
    -> ``(B, N1, mlp[-1])``.
    """

    def __init__(self, radius: float, nsample: int, in_channels: int, mlp: Sequence[int], *, knn: bool = True) -> None:
        super().__init__()
        self.radius = check_radii("radius", radius)[0]
        self.nsample = check_positive_int("nsample", nsample)
        self.knn = knn
        self.in_channels = in_channels
        self.mlp = SharedMLP(3 + 2 * in_channels, mlp)
        self.out_channels = self.mlp.out_channels

    def neighbours(self, xyz1: Tensor, xyz2: Tensor) -> Tensor:
        """``(B, N1, K)`` indices into frame 2, ``K = min(nsample, N2)``."""
        k = min(self.nsample, xyz2.shape[1])
        idx = ops.knn(xyz1, xyz2, k).idx
        if self.knn:
            return idx
        nb = ops.ball_query(xyz1, xyz2, self.radius, k)
        return torch.where((nb.count >= k).unsqueeze(-1), nb.idx, idx)

    def forward(self, xyz1: Tensor, xyz2: Tensor, f1: Tensor, f2: Tensor) -> Tensor:
        idx = self.neighbours(xyz1, xyz2)
        K = idx.shape[2]
        x = torch.cat(
            [ops.gather(xyz2, idx) - xyz1.unsqueeze(2), ops.gather(f2, idx), f1.unsqueeze(2).expand(-1, -1, K, -1)], dim=-1
        )
        return self.mlp(x).amax(dim=2)


class SetUpConv(nn.Module):
    """FlowNet3D set upconv: every fine point groups coarse points, pools
    ``mlp(f2_j, x2_j - x1_i)``, concatenates its own skip features and applies ``mlp2``.

    Neighbours: with ``knn=True`` (default, the original ``set_upconv_module`` as FlowNet3D
    calls it) the ``nsample`` nearest coarse points, so every fine point receives
    features. With ``knn=False`` the ``nsample`` nearest within ``radius``; the pool runs
    over the real neighbours only, and a fine point with no coarse point within
    ``radius`` receives a zero vector in place of the pooled features (never the
    features of coarse point 0, which an unmasked gather would borrow).

    Shapes: xyz1 ``(B, N1, 3)`` fine, xyz2 ``(B, N2, 3)`` coarse, f1 ``(B, N1, C1)`` or
    None, f2 ``(B, N2, C2)`` -> ``(B, N1, out_channels)``.
    """

    def __init__(
        self,
        radius: float,
        nsample: int,
        in_channels: int,
        skip_channels: int,
        mlp: Sequence[int],
        mlp2: Sequence[int],
        *,
        knn: bool = True,
    ) -> None:
        super().__init__()
        self.radius = check_radii("radius", radius)[0]
        self.nsample = check_positive_int("nsample", nsample)
        self.knn = knn
        self.mlp = SharedMLP(3 + in_channels, mlp) if mlp else None
        c = mlp[-1] if mlp else 3 + in_channels
        self.mlp2 = SharedMLP(c + skip_channels, mlp2) if mlp2 else None
        self.out_channels = mlp2[-1] if mlp2 else c + skip_channels

    def neighbours(self, xyz1: Tensor, xyz2: Tensor) -> tuple[Tensor, Tensor | None]:
        """``(B, N1, K)`` indices into the coarse points and the ``(B, N1, K)`` mask of
        real neighbours (``None`` with kNN: every slot is real)."""
        k = min(self.nsample, xyz2.shape[1])
        if self.knn:
            return ops.knn(xyz1, xyz2, k).idx, None
        nb = ops.ball_query(xyz1, xyz2, self.radius, k)
        return nb.idx, nb.mask

    def forward(self, xyz1: Tensor, xyz2: Tensor, f1: Tensor | None, f2: Tensor) -> Tensor:
        idx, mask = self.neighbours(xyz1, xyz2)
        x = torch.cat([ops.gather(f2, idx), ops.gather(xyz2, idx) - xyz1.unsqueeze(2)], dim=-1)
        if self.mlp is not None:
            x = self.mlp(x)
        x = masked_max(x, mask, dim=2)
        if f1 is not None:
            x = torch.cat([x, f1], dim=-1)
        return self.mlp2(x) if self.mlp2 is not None else x
