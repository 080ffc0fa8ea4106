"""Augmentation applied identically to every frame of a sequence (and to its flow).

``Augment(rotate_z=180, scale=(0.9, 1.1), scale_per_axis=True, flip_x=True, jitter=0.0)``
draws one linear map ``A`` per sequence (a rotation about the vertical axis by
``U(-rotate_z, rotate_z)`` degrees, a scale ``U(*scale)`` per axis or for all, a mirror of
x with probability 1/2) and applies it to ``points`` and to every displacement
(``flow``, ``backward_flow``, ``ego_flow``); a linear map carries displacements exactly as it carries
positions, so the augmented flow is the flow of the augmented points. ``jitter`` adds
Gaussian noise to the observed points only.

``ego_shift=d`` (scene flow on driving data: each frame in its own sensor coordinates, x the
way the sensor drives, time forward, the flow that of frame T-2 to T-1) makes the ego drive
``U(-d, d)`` metres further per frame than it did: frame k moves by ``-(k - (T-2)) * delta``
along x, the flow (and ``ego_flow``) by ``-delta`` and every backward flow by ``+delta``, so
static things look as they would from a drive at another speed (everything else keeps its own
motion). It stops a network from learning each training street's speed by heart; the scan
rings stay centred where the sensor really was. The random draw is a function of ``(seed,
epoch, index)`` alone, so the same sample gets the same augmentation in any worker and after a
resume.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

VECTOR_KEYS = ("flow", "backward_flow", "ego_flow")


class Augment:
    def __init__(self, rotate_z: float = 0.0, scale: tuple[float, float] | None = None, scale_per_axis: bool = True,
                 flip_x: bool = False, jitter: float = 0.0, vertical_axis: int = 2, ego_shift: float = 0.0):
        if rotate_z < 0:
            raise ValueError(f"augment.rotate_z must be >= 0 degrees, got {rotate_z}")
        if scale is not None and (len(scale) != 2 or not 0 < scale[0] <= scale[1]):
            raise ValueError(f"augment.scale must be [low, high] with 0 < low <= high, got {scale}")
        if jitter < 0:
            raise ValueError(f"augment.jitter must be >= 0, got {jitter}")
        if vertical_axis not in (0, 1, 2):
            raise ValueError(f"augment.vertical_axis must be 0, 1 or 2, got {vertical_axis}")
        if ego_shift < 0 or (ego_shift and vertical_axis == 0):
            raise ValueError(f"augment.ego_shift must be >= 0 metres along x, the driving axis (vertical_axis not 0), "
                             f"got {ego_shift} with vertical_axis {vertical_axis}")
        self.ego_shift = float(ego_shift)
        self.rotate_z, self.scale, self.scale_per_axis = float(rotate_z), scale, bool(scale_per_axis)
        self.flip_x, self.jitter, self.vertical_axis = bool(flip_x), float(jitter), vertical_axis

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> Augment | None:
        if not cfg:
            return None
        known = {"rotate_z", "scale", "scale_per_axis", "flip_x", "jitter", "vertical_axis", "ego_shift"}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"data.augment has no option(s) {', '.join(unknown)}; options: {', '.join(sorted(known))}")
        return cls(**{k: (tuple(v) if k == "scale" else v) for k, v in cfg.items()})

    def matrix(self, rng: np.random.Generator) -> np.ndarray:
        A = np.eye(3)
        if self.rotate_z:
            a = np.deg2rad(rng.uniform(-self.rotate_z, self.rotate_z))
            c, s = np.cos(a), np.sin(a)
            i, j = [k for k in range(3) if k != self.vertical_axis]
            R = np.eye(3)
            R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
            A = R @ A
        if self.scale is not None:
            n = 3 if self.scale_per_axis else 1
            A = np.diag(np.broadcast_to(rng.uniform(self.scale[0], self.scale[1], n), (3,))) @ A
        if self.flip_x and rng.uniform() < 0.5:
            A = np.diag([-1.0, 1.0, 1.0]) @ A
        return A

    def __call__(self, item: dict[str, torch.Tensor], rng: np.random.Generator) -> dict[str, torch.Tensor]:
        A = torch.from_numpy(self.matrix(rng))
        out = dict(item)
        pts = item["points"]
        moved = {k: item[k].double() for k in ("points", *VECTOR_KEYS) if k in item}
        if self.ego_shift:
            if "flow" not in item or pts.dim() != 3 or pts.shape[0] < 2:
                raise ValueError("augment.ego_shift needs scene-flow items of at least 2 frames (points (T, N, 3) and flow)")
            delta = rng.uniform(-self.ego_shift, self.ego_shift)
            T = pts.shape[0]
            steps = torch.arange(T, dtype=torch.float64) - (T - 2)  # frames after the flow's reference
            moved["points"][..., 0] -= steps[:, None] * delta
            moved["flow"][..., 0] -= delta
            if "ego_flow" in moved:  # what the shifted drive alone would give
                moved["ego_flow"][..., 0] -= delta
            if "backward_flow" in moved:
                moved["backward_flow"][..., 0] += delta
        out["points"] = (moved["points"] @ A.T).to(pts.dtype)
        for k in VECTOR_KEYS:
            if k in item:
                out[k] = (moved[k] @ A.T).to(item[k].dtype)
        if self.jitter:
            noise = torch.from_numpy(rng.normal(0, self.jitter, tuple(pts.shape)))
            out["points"] = out["points"] + noise.to(pts.dtype)
        return out


def sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, epoch, index, 0xA06])))
