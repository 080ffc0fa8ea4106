"""The three networks of the paper's toy experiment (Sec. 4, Table "toy"), at most three
layers each, kernels of size 3 (paper: "We only allow three layers of neurons ... and
convolution kernel sizes of no larger than 3").

* ``faf_toy``: Fast-and-Furious style. The occupancy grid of every frame is a bird's-eye
  view with the vertical axis as channels; two 3x3x3 convolutions (16 channels, ReLU) over
  (time, x, y), zero padding, stride 1 (dense "same" semantics), a global max pool and a
  fully-connected layer.
* ``minknet_toy``: MinkowskiNet style. Two 3x3x3x3 sparse convolutions (16 channels, ReLU)
  on the 4D (x, y, z, t) occupancy with MinkowskiEngine's semantics: outputs only at the
  occupied sites (stride 1, so the output coordinates are the input coordinates), then a
  global max pool over the sites and a fully-connected layer.
* ``meteornet_toy``: one Meteor-ind module (MLP [16, 16] on ``[x_j - x_i, t' - t]`` over
  every pair of points of the sequence), a max pool and a fully-connected layer.

The grids are huge (2000^3 cells at 0.05) and almost empty, so both grid networks compute
*exactly* what their dense (or sparse) definition computes, but only where it is not
constant: with one-hot occupancy the first convolution is a sum of kernel slices at the
27 sites around each particle; everywhere else it equals ``ReLU(b1)``, so the second
convolution is ``ReLU(b2 + sum W2 ReLU(b1))`` over the in-grid part of its window, which
takes one value per border type (low / interior / high in t, x and y). The global max pool
takes those background values into account wherever a site of that type exists outside
the particles' reach. Exactness against a dense convolution is tested on small grids.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..nn import MeteorModule
from .registry import register_model

CUBE = 100.0
#: the most grid sites near particles FaFToy takes in one call (27 a particle: 2^31 is 80 million particles)
MAX_SITES = 1 << 31


def voxelize(points: Tensor, grid: float) -> tuple[Tensor, int]:
    """points ``(B, T, 1, 3)`` in [0, CUBE] -> integer cells ``(B, T, 3)`` and cells per axis."""
    cells = max(1, math.ceil(CUBE / grid - 1e-9))
    idx = torch.floor(points[:, :, 0, :] / grid).long().clamp_(0, cells - 1)
    return idx, cells


def _offsets(n: int, device) -> Tensor:
    r = torch.arange(-n, n + 1, device=device)
    return torch.cartesian_prod(r, r, r)  # ((2n+1)^3, 3)


class FaFToy(nn.Module):
    """See the module docstring. Input points ``(B, 4, 1, 3)`` -> logits ``(B, 4)``."""

    points_per_frame = 1  # one particle a frame (meteornet.deploy exports that size)

    def __init__(self, grid: float, channels: int = 16, num_classes: int = 4, num_frames: int = 4) -> None:
        super().__init__()
        self.grid, self.num_frames = float(grid), num_frames
        self.cells = max(1, math.ceil(CUBE / grid - 1e-9))
        self.conv1 = nn.Conv3d(self.cells, channels, 3, padding=1)  # channels = vertical cells
        self.conv2 = nn.Conv3d(channels, channels, 3, padding=1)
        self.fc = nn.Linear(channels, num_classes)

    # ---------------------------------------------------------------- exact sparse evaluation
    def _conv1_at(self, sites: Tensor, q: Tensor, zq: Tensor) -> Tensor:
        """Pre-activation of conv1 at ``sites (U, 3)`` (t, x, y), each with the particles
        of its sample ``q (U, T, 3)`` (t, x, y) and their vertical cells ``zq (U, T)``."""
        delta = q - sites.unsqueeze(1)  # (U, T, 3): input position - output position
        near = (delta.abs() <= 1).all(-1)  # (U, T)
        kidx = ((delta + 1).clamp(0, 2) * torch.tensor([9, 3, 1], device=q.device)).sum(-1)  # (U, T)
        w = self.conv1.weight.flatten(2)  # (C, Z, 27)
        contrib = w[:, zq, kidx] * near  # (C, U, T)
        return contrib.sum(-1).t() + self.conv1.bias  # (U, C)

    def _background_table(self, T: int, G: int) -> tuple[Tensor, Tensor]:
        """conv2's pre-activation at a site with no particle in reach, for each of the 64
        border types (per axis: 0 low, 1 interior, 2 high, 3 a single cell), and how
        many sites of each type the grid has."""
        dev = self.conv2.weight.device
        allowed = torch.tensor([[0, 1, 1], [1, 1, 1], [1, 1, 0], [0, 1, 0]], dtype=torch.bool, device=dev)  # type x (-1,0,1)
        mask = (allowed.view(4, 1, 1, 3, 1, 1) & allowed.view(1, 4, 1, 1, 3, 1) & allowed.view(1, 1, 4, 1, 1, 3))
        mask = mask.reshape(64, 27).to(self.conv2.weight.dtype)
        per_offset = torch.einsum("ock,c->ko", self.conv2.weight.flatten(2), F.relu(self.conv1.bias))  # (27, C)
        table = self.conv2.bias + mask @ per_offset  # (64, C)

        def counts(n: int) -> list[int]:
            return [0, 0, 0, 1] if n == 1 else [1, n - 2, 1, 0]

        ct, cx, cy = (torch.tensor(counts(n), device=dev) for n in (T, G, G))
        sizes = (ct.view(4, 1, 1) * cx.view(1, 4, 1) * cy.view(1, 1, 4)).reshape(64)
        return table, sizes

    @staticmethod
    def _types(c: Tensor, n: int) -> Tensor:
        if n == 1:
            return torch.full_like(c, 3)
        return torch.where(c == 0, 0, torch.where(c == n - 1, 2, 1))

    def forward(self, points: Tensor) -> Tensor:
        if points.dim() != 4 or points.shape[1] != self.num_frames or points.shape[2] != 1:
            raise ValueError(f"FaFToy takes points (B, {self.num_frames}, 1, 3), got {tuple(points.shape)}")
        _check_particles("FaFToy", points)
        B, T = points.shape[:2]
        dev = points.device
        v, G = voxelize(points, self.grid)
        t = torch.arange(T, device=dev).expand(B, T)
        q = torch.stack([t, v[..., 0], v[..., 1]], -1)  # (B, T, 3) particle sites in (t, x, y)
        zq = v[..., 2]
        size = torch.tensor([T, G, G], device=dev)
        span = torch.tensor([(T + 6) * (G + 6) * (G + 6), (G + 6) * (G + 6), G + 6, 1], device=dev)

        def encode(b: Tensor, site: Tensor) -> Tensor:  # unique integer per (sample, site)
            return b * span[0] + (site[..., 0] + 3) * span[1] + (site[..., 1] + 3) * span[2] + site[..., 2] + 3

        def decode(key: Tensor) -> tuple[Tensor, Tensor]:
            b = key // span[0]
            r = key % span[0]
            site = torch.stack([r // span[1], (r % span[1]) // span[2], r % span[2]], -1) - 3
            return b, site

        off = _offsets(1, dev)  # (27, 3) in conv weight order
        # 1. conv1 differs from ReLU(b1) only at the sites within 1 of a particle
        s1 = q.unsqueeze(2) + off.view(1, 1, 27, 3)  # (B, T, 27, 3)
        b1 = torch.arange(B, device=dev).view(B, 1, 1).expand(B, T, 27)
        ok1 = ((s1 >= 0) & (s1 < size)).all(-1)
        keys1 = torch.unique(encode(b1, s1)[ok1])
        # at most 27 sites a particle: the bound lets torch.export size what follows within int64 (ONNX)
        torch._check(keys1.shape[0] <= MAX_SITES)
        bu1, site1 = decode(keys1)
        d = F.relu(self._conv1_at(site1, q[bu1], zq[bu1])) - F.relu(self.conv1.bias)  # (U1, C) change from background
        # 2. each of them changes conv2 at the 27 sites whose window holds it:
        #    pre2(s) = background(type of s) + sum_{n = s + delta} W2[delta] d(n)
        w2 = self.conv2.weight.flatten(2).permute(2, 1, 0)  # (27, Cin, Cout)
        contrib = torch.einsum("uc,kcd->ukd", d, w2)  # (U1, 27, C): to the site s = n - delta
        s2 = site1.unsqueeze(1) - off.unsqueeze(0)  # (U1, 27, 3)
        ok2 = ((s2 >= 0) & (s2 < size)).all(-1)
        keys2 = encode(bu1.unsqueeze(1).expand(-1, 27), s2)[ok2]
        u2, inv = torch.unique(keys2, return_inverse=True)
        agg = contrib.new_zeros((u2.shape[0], contrib.shape[-1])).index_add_(0, inv, contrib[ok2])
        bu2, site2 = decode(u2)
        table, sizes = self._background_table(T, G)
        typ = (self._types(site2[:, 0], T) * 16 + self._types(site2[:, 1], G) * 4 + self._types(site2[:, 2], G))
        a2 = F.relu(table[typ] + agg)  # (U2, C)
        C = a2.shape[1]
        pooled = a2.new_full((B, C), float("-inf")).scatter_reduce(
            0, bu2.unsqueeze(1).expand(-1, C), a2, reduce="amax", include_self=True
        )
        # 3. background sites: every type of which some site lies outside all reaches
        # (a bincount of B * 64 bins, written as a scatter-add: bincount's length depends on the values,
        # which torch.export cannot bound)
        slot = bu2 * 64 + typ
        affected = torch.zeros(B * 64, dtype=torch.long, device=dev).scatter_add(0, slot, torch.ones_like(slot)).view(B, 64)
        exists = affected < sizes  # (B, 64)
        bg = F.relu(table).unsqueeze(0).masked_fill(~exists.unsqueeze(-1), float("-inf")).amax(1)  # (B, C)
        return self.fc(torch.maximum(pooled, bg))

    # ---------------------------------------------------------------- dense reference (small grids)
    def dense_forward(self, points: Tensor) -> Tensor:
        """The same network evaluated densely (for tests on small grids)."""
        B, T = points.shape[:2]
        v, G = voxelize(points, self.grid)
        x = points.new_zeros((B, G, T, G, G))  # (B, Z channels, t, x, y)
        b = torch.arange(B).repeat_interleave(T)
        t = torch.arange(T).repeat(B)
        x[b, v[..., 2].reshape(-1), t, v[..., 0].reshape(-1), v[..., 1].reshape(-1)] = 1.0
        h = F.relu(self.conv2(F.relu(self.conv1(x))))
        return self.fc(h.amax(dim=(2, 3, 4)))


class MinkNetToy(nn.Module):
    """See the module docstring. Input points ``(B, 4, 1, 3)`` -> logits ``(B, 4)``."""

    points_per_frame = 1  # one particle a frame (meteornet.deploy exports that size)

    def __init__(self, grid: float, channels: int = 16, num_classes: int = 4, num_frames: int = 4) -> None:
        super().__init__()
        self.grid, self.num_frames = float(grid), num_frames
        self.w1 = nn.Parameter(torch.empty(81, channels))
        self.b1 = nn.Parameter(torch.zeros(channels))
        self.w2 = nn.Parameter(torch.empty(81, channels, channels))
        self.b2 = nn.Parameter(torch.zeros(channels))
        self.fc = nn.Linear(channels, num_classes)
        # PyTorch's default for convolutions: U(+-1/sqrt(fan_in)), fan_in = in channels x 81
        for w, b, fan_in in ((self.w1, self.b1, 81), (self.w2, self.b2, 81 * channels)):
            nn.init.uniform_(w, -1 / math.sqrt(fan_in), 1 / math.sqrt(fan_in))
            nn.init.uniform_(b, -1 / math.sqrt(fan_in), 1 / math.sqrt(fan_in))

    def forward(self, points: Tensor) -> Tensor:
        if points.dim() != 4 or points.shape[1] != self.num_frames or points.shape[2] != 1:
            raise ValueError(f"MinkNetToy takes points (B, {self.num_frames}, 1, 3), got {tuple(points.shape)}")
        _check_particles("MinkNetToy", points)
        B, T = points.shape[:2]
        v, _ = voxelize(points, self.grid)
        t = torch.arange(T, device=points.device).view(1, T, 1).expand(B, T, 1)
        c = torch.cat([v, t], -1)  # (B, T, 4) occupied sites (x, y, z, t)
        delta = c.unsqueeze(1) - c.unsqueeze(2)  # (B, i, j, 4): input site j relative to output site i
        near = (delta.abs() <= 1).all(-1).to(points.dtype)  # (B, T, T)
        kidx = ((delta + 1).clamp(0, 2) * torch.tensor([27, 9, 3, 1], device=points.device)).sum(-1)
        a1 = F.relu((self.w1[kidx] * near.unsqueeze(-1)).sum(2) + self.b1)  # (B, T, C)
        a2 = F.relu(torch.einsum("bij,bijcd,bjc->bid", near, self.w2[kidx], a1) + self.b2)
        return self.fc(a2.amax(1))


class MeteorNetToy(nn.Module):
    """See the module docstring. Input points ``(B, 4, 1, 3)`` -> logits ``(B, 4)``."""

    points_per_frame = 1  # one particle a frame (meteornet.deploy exports that size)

    def __init__(self, channels: int = 16, num_classes: int = 4, num_frames: int = 4, radius: float = 200.0) -> None:
        super().__init__()
        self.num_frames = num_frames
        self.meteor = MeteorModule(num_frames, [radius] * num_frames, num_frames, 0, (channels, channels))
        self.fc = nn.Linear(channels, num_classes)

    def forward(self, points: Tensor) -> Tensor:
        if points.dim() != 4 or points.shape[1] != self.num_frames or points.shape[2] != 1:
            raise ValueError(f"MeteorNetToy takes points (B, {self.num_frames}, 1, 3), got {tuple(points.shape)}")
        _check_particles("MeteorNetToy", points)
        B, T = points.shape[:2]
        xyz = points.reshape(B, T, 3)
        time = torch.arange(T, device=points.device).expand(B, T)
        centres = time  # every point is a centre
        out = self.meteor(xyz, time, centres=centres)
        return self.fc(out.features.amax(1))


def _check_particles(name: str, points: Tensor) -> None:
    from ..ops._validate import check_float

    check_float("points", points, shape=(None, None, 1, 3))  # names NaN / inf
    if points.shape[0] == 0:
        raise ValueError(f"{name}: points holds no sequence (batch size B=0); pass at least one")


@register_model(task="toy")
def faf_toy(grid: float = 1.0, channels: int = 16, num_classes: int = 4) -> FaFToy:
    """FaF-toy: two 3x3x3 conv16 over (t, x, y), vertical cells as channels, max pool, fc."""
    return FaFToy(grid, channels, num_classes)


@register_model(task="toy")
def minknet_toy(grid: float = 1.0, channels: int = 16, num_classes: int = 4) -> MinkNetToy:
    """MinkNet-toy: two 3x3x3x3 sparse conv16 on the 4D occupancy, max pool, fc."""
    return MinkNetToy(grid, channels, num_classes)


@register_model(task="toy")
def meteornet_toy(channels: int = 16, num_classes: int = 4, radius: float = 200.0) -> MeteorNetToy:
    """MeteorNet-toy: one Meteor-ind module (MLP [16, 16]) over all pairs, max pool, fc."""
    return MeteorNetToy(channels, num_classes, radius=radius)
