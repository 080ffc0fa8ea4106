"""PointNet++ set abstraction and the Meteor module."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import ops
from ..ops._validate import (
    check_float,
    check_int_tensor,
    check_positive_int,
    check_radii,
    is_scalar_radius,
)
from .mlp import SharedMLP, masked_max


class SampledSet(NamedTuple):
    """Output of a set-abstraction layer.

    Attributes:
        xyz: ``(B, M, 3)`` centre coordinates (zeros for a global pooling layer).
        time: ``(B, M)`` int64 frame of every centre (Meteor modules; zeros otherwise).
        features: ``(B, M, C)`` learned features.
        idx: ``(B, M)`` indices of the centres in the input (``None`` after global pooling).
        positions: ``(B, M, T, 3)`` the centres' estimated positions in every frame
            (chained grouping only, else ``None``), to be passed to the next layer.
    """

    xyz: Tensor
    time: Tensor
    features: Tensor
    idx: Tensor | None
    positions: Tensor | None = None


def grouped_mlp(
    mlp: SharedMLP, geo: Tensor, idx: Tensor, point_feats: Tensor | None, centre_feats: Tensor | None, split: bool = True
) -> Tensor:
    """``MAX_k mlp([geo_k, point_feats[idx_k], centre_feats])`` over the neighbours ``k``.

    geo ``(B, M, K, G)`` per-neighbour inputs (offsets, time), idx ``(B, M, K)``,
    point_feats ``(B, N, C)``, centre_feats ``(B, M, C)`` -> ``(B, M, C_out)``.

    With ``split`` the first linear layer is evaluated by parts: the point features are
    projected once per point (N rows) and the projections gathered, instead of gathering
    raw features and multiplying M*K rows (4-16x more in MeteorNet-seg); the centre
    features are projected once per centre. Same arithmetic up to rounding order. It is
    used only where the features are at least as wide as the first layer (otherwise
    gathering the projections moves more memory than it saves).
    """
    C1 = mlp.layers[0].out_features
    if not split or point_feats is None or point_feats.shape[-1] < C1:
        parts = [geo]
        if point_feats is not None:
            parts.append(ops.gather(point_feats, idx))
            if centre_feats is not None:
                parts.append(centre_feats.unsqueeze(2).expand(-1, -1, idx.shape[2], -1))
        return mlp(torch.cat(parts, dim=-1)).amax(dim=2)
    weight, bias = mlp.first_linear()
    G = geo.shape[-1]
    h = F.linear(geo, weight[:, :G], bias)  # (B, M, K, C1)
    inplace = not torch.is_grad_enabled()
    if point_feats is not None:
        C = point_feats.shape[-1]
        proj = ops.gather(F.linear(point_feats, weight[:, G : G + C]), idx)  # (B, M, K, C1)
        h = h.add_(proj) if inplace else h + proj
        if centre_feats is not None:
            own = F.linear(centre_feats, weight[:, G + C :]).unsqueeze(2)  # (B, M, 1, C1)
            h = h.add_(own) if inplace else h + own
    return mlp.rest(h).amax(dim=2)


def _check_inputs(xyz: Tensor, features: Tensor | None, in_channels: int, lengths: Tensor | None):
    check_float("xyz", xyz, shape=(None, None, 3))
    B, N, _ = xyz.shape
    if N == 0:
        raise ValueError("xyz holds no points")
    got = 0 if features is None else features.shape[-1]
    if got != in_channels:
        raise ValueError(f"this layer was built for {in_channels} feature channels, got {got}")
    if features is not None:
        check_float("features", features, shape=(B, N, in_channels))
    if lengths is not None:
        lengths = check_int_tensor("lengths", lengths, shape=(B,), low=1, high=N)
    return B, N, lengths


def _pool_all(h: Tensor, lengths: Tensor | None) -> Tensor:
    """Max over all (valid) points: ``(B, N, C) -> (B, 1, C)``."""
    if lengths is None:
        return h.amax(dim=1, keepdim=True)
    valid = torch.arange(h.shape[1], device=h.device).unsqueeze(0) < lengths.unsqueeze(1)  # (B, N)
    return masked_max(h.unsqueeze(1), valid.unsqueeze(1), dim=2)


class SetAbstraction(nn.Module):
    """PointNet++ single-scale set abstraction.

    Sample ``npoint`` centres by FPS, group the ``nsample`` nearest points within
    ``radius`` of each, apply a shared MLP to ``[x_j - x_i, f_j]`` and max-pool:
    ``h(x_i) = MAX_{j in N(i)} mlp(x_j - x_i, f_j)``. With ``npoint=None`` the layer pools
    all points into one (``[x_j, f_j]``, absolute coordinates, as PointNet++).

    Shapes:
        xyz ``(B, N, 3)``, features ``(B, N, C)`` or None, lengths ``(B,)`` ->
        :class:`SampledSet` with ``M = npoint`` (or 1) centres and ``mlp[-1]`` channels.
    """

    def __init__(
        self,
        npoint: int | None,
        radius: float | None,
        nsample: int | None,
        in_channels: int,
        mlp: Sequence[int],
        *,
        mode: str = "nearest",
        fps_start: str = "lexmin",
    ) -> None:
        super().__init__()
        self.npoint = None if npoint is None else check_positive_int("npoint", npoint)
        if self.npoint is not None:
            self.radius = check_radii("radius", radius)[0]
            self.nsample = check_positive_int("nsample", nsample)
        self.in_channels = in_channels
        self.mode = mode
        self.fps_start = fps_start
        self.mlp = SharedMLP(3 + in_channels, mlp)
        self.out_channels = self.mlp.out_channels
        self.split_first = True  # evaluate the first layer by parts (see grouped_mlp)

    def forward(
        self, xyz: Tensor, features: Tensor | None = None, *, lengths: Tensor | None = None, centres: Tensor | None = None
    ) -> SampledSet:
        B, N, lengths = _check_inputs(xyz, features, self.in_channels, lengths)
        zeros_t = torch.zeros((B, 1), dtype=torch.long, device=xyz.device)
        if self.npoint is None:
            x = xyz if features is None else torch.cat([xyz, features], dim=-1)  # (B, N, 3 + C)
            return SampledSet(xyz.new_zeros((B, 1, 3)), zeros_t, _pool_all(self.mlp(x), lengths), None)
        if centres is None:
            centres = ops.farthest_point_sample(xyz, self.npoint, lengths=lengths, start=self.fps_start)
        new_xyz = ops.gather(xyz, centres)  # (B, M, 3)
        nb = ops.ball_query(new_xyz, xyz, self.radius, self.nsample, point_lengths=lengths, mode=self.mode)
        offsets = ops.gather(xyz, nb.idx) - new_xyz.unsqueeze(2)  # (B, M, K, 3)
        new_features = grouped_mlp(self.mlp, offsets, nb.idx, features, None, self.split_first)  # (B, M, C')
        return SampledSet(new_xyz, zeros_t.expand(B, new_xyz.shape[1]), new_features, centres)


class MeteorModule(nn.Module):
    """The Meteor module (paper Sec. 3.2): a shared MLP over spatiotemporal neighbourhoods.

    For every centre ``p_i`` (frame ``t``), sampled by FPS over the points of all frames
    (or given), and every neighbour ``p_j`` (frame ``t'``):

    * ``variant="ind"`` (Meteor-ind): ``h_i = MAX_j zeta(f_j, x_j - x_i, t' - t)``;
    * ``variant="rel"`` (Meteor-rel): ``h_i = MAX_j zeta(f_j, f_i, x_j - x_i, t' - t)``.

    Neighbourhoods:

    * ``grouping="direct"``: ``N_d = {j : ||x_j - x_i|| < r(|t' - t|)}`` with ``radius`` a
      list indexed by ``|t' - t|`` (non-decreasing, ``r(0) > 0``; offsets past the list
      are never neighbours) or one float for every offset;
    * ``grouping="chained"``: ``N_c = {j : ||x_j - x'_i(t')|| < r}`` where ``positions``
      ``(B, N, T, 3)`` holds every point's estimated position in every frame (from
      :func:`meteornet.ops.chain_flow`); ``radius`` a float (the paper's default) or a list.

    The MLP input is ``[x_j - x_i, t' - t, f_j (, f_i)]``; ``time_encoding="absolute"``
    feeds ``t'`` instead of ``t' - t``, as the original code did. ``npoint=None`` pools
    all points into one (``[x_j, t', f_j]``), for the end of a classifier. ``mlp_bias`` and
    ``bn_eps`` are the MLP's (:class:`SharedMLP`: ``bias``, ``eps``).

    Shapes:
        xyz ``(B, N, 3)``, time ``(B, N)`` int frame indices, features ``(B, N, C)`` or
        None, positions ``(B, N, T, 3)`` (chained), lengths ``(B,)``, centres ``(B, M)``
        optional indices of the centres (skips FPS), centre_positions ``(B, M, T, 3)``
        (chained: the centres' positions alone, from :func:`meteornet.ops.chain_flow_at`, in
        place of ``positions``) -> :class:`SampledSet`.
    """

    def __init__(
        self,
        npoint: int | None,
        radius: float | Sequence[float] | None,
        nsample: int | None,
        in_channels: int,
        mlp: Sequence[int],
        *,
        variant: str = "ind",
        grouping: str = "direct",
        time_encoding: str = "relative",
        mode: str = "nearest",
        fps_start: str = "lexmin",
        mlp_bias: bool = False,
        bn_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        if variant not in ("ind", "rel"):
            raise ValueError(f"variant must be 'ind' or 'rel', got {variant!r}")
        if grouping not in ("direct", "chained"):
            raise ValueError(f"grouping must be 'direct' or 'chained', got {grouping!r}")
        if time_encoding not in ("relative", "absolute"):
            raise ValueError(f"time_encoding must be 'relative' or 'absolute', got {time_encoding!r}")
        self.npoint = None if npoint is None else check_positive_int("npoint", npoint)
        self.variant, self.grouping, self.time_encoding = variant, grouping, time_encoding
        self.radius: float | list[float] | None = None
        if self.npoint is not None:
            radii = check_radii("radius", radius, non_decreasing=True)
            self.radius = radii[0] if is_scalar_radius(radius) else radii
            self.nsample = check_positive_int("nsample", nsample)
        self.in_channels = in_channels
        self.mode, self.fps_start = mode, fps_start
        width = 3 + 1 + in_channels + (in_channels if variant == "rel" else 0)
        self.mlp = SharedMLP(width, mlp, bias=mlp_bias, eps=bn_eps)
        self.out_channels = self.mlp.out_channels
        self.split_first = True  # evaluate the first layer by parts (see grouped_mlp)

    def sample_centres(self, xyz: Tensor, lengths: Tensor | None = None) -> Tensor:
        """This layer's FPS centres of ``xyz`` (B, N, 3): ``(B, npoint)`` indices, with its own
        ``npoint`` and ``fps_start`` (a caller that needs them first, e.g. to chain the flow of
        the centres alone, passes them back as ``centres=``)."""
        return ops.farthest_point_sample(xyz, self.npoint, lengths=lengths, start=self.fps_start)

    def _time_feature(self, t_nbr: Tensor, t_centre: Tensor | None, dtype) -> Tensor:
        if self.time_encoding == "absolute" or t_centre is None:
            return t_nbr.to(dtype).unsqueeze(-1)
        return (t_nbr - t_centre.unsqueeze(-1)).to(dtype).unsqueeze(-1)

    def forward(
        self,
        xyz: Tensor,
        time: Tensor,
        features: Tensor | None = None,
        *,
        positions: Tensor | None = None,
        lengths: Tensor | None = None,
        centres: Tensor | None = None,
        centre_positions: Tensor | None = None,
    ) -> SampledSet:
        B, N, lengths = _check_inputs(xyz, features, self.in_channels, lengths)
        time = check_int_tensor("time", time, shape=(B, N))
        if centre_positions is not None:
            if centres is None:
                raise ValueError("centre_positions (B, M, T, 3) go with the centres (B, M) they belong to")
            check_float("centre_positions", centre_positions, shape=(B, centres.shape[1], None, 3))
        if self.grouping == "chained":
            if positions is None and centre_positions is None:
                raise ValueError("grouping='chained' needs positions (B, N, T, 3), e.g. from ops.chain_flow "
                                 "(or centres with their centre_positions, from ops.chain_flow_at)")
            if positions is not None:
                check_float("positions", positions, shape=(B, N, None, 3))
        if self.npoint is None:
            parts = [xyz, self._time_feature(time, None, xyz.dtype)]
            if features is not None:
                parts.append(features)
                if self.variant == "rel":  # no centre: the global max of the features stands in
                    parts.append(_pool_all(features, lengths).expand(B, N, -1))
            pooled = _pool_all(self.mlp(torch.cat(parts, -1)), lengths)
            return SampledSet(xyz.new_zeros((B, 1, 3)), torch.zeros((B, 1), dtype=torch.long, device=xyz.device), pooled, None)
        if centres is None:
            centres = self.sample_centres(xyz, lengths)
        new_xyz = ops.gather(xyz, centres)  # (B, M, 3)
        new_time = ops.gather(time, centres)  # (B, M)
        if centre_positions is not None:
            new_pos = centre_positions
        elif positions is not None:
            new_pos = ops.gather(positions.flatten(2), centres).unflatten(2, positions.shape[2:])
        else:
            new_pos = None
        query = new_pos if self.grouping == "chained" else new_xyz  # (B, M, T, 3) or (B, M, 3)
        nb = ops.spatiotemporal_ball_query(
            query, xyz, self.radius, self.nsample, query_time=new_time, point_time=time, point_lengths=lengths, mode=self.mode
        )
        geo = torch.cat(
            [
                ops.gather(xyz, nb.idx) - new_xyz.unsqueeze(2),  # (B, M, K, 3)
                self._time_feature(ops.gather(time, nb.idx), new_time, xyz.dtype),  # (B, M, K, 1)
            ],
            dim=-1,
        )
        own = ops.gather(features, centres) if (features is not None and self.variant == "rel") else None
        new_features = grouped_mlp(self.mlp, geo, nb.idx, features, own, self.split_first)  # (B, M, C')
        return SampledSet(new_xyz, new_time, new_features, centres, new_pos)
