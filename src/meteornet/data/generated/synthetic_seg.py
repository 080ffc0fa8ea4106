"""Embedded semantic segmentation data: a street scene whose classes partly differ only by motion.

Every sequence is generated from ``(seed, split, index)`` alone. A scene (``extent x
extent`` metres, sensor at the origin) holds:

* static stuff: the ground (``z = 0``), 2-4 buildings (tall boxes along the borders),
  3-6 poles (thin cylinders) and 3-6 vegetation blobs (bumpy ellipsoids);
* 4-8 cars (a body box with a cabin box on top), each *parked* or *moving* with equal
  probability; a moving car drives along its heading at 0.4-1.2 m per frame and turns
  slowly;
* 4-8 persons (a cylinder torso on a narrower cylinder for the legs, a sphere head), each
  *standing* or *walking* (0.1-0.25 m per frame along its heading).

Parked and moving cars, standing and walking persons draw their shape, size, position
and heading from the same distributions: within one frame they look alike, so only the
motion across frames tells them apart (a one-frame model cannot; MeteorNet can).

Every frame samples ``num_points`` points anew (no point recurs). They are allotted to six
groups by ``shares`` (ground, buildings, poles, vegetation, cars, persons), area-weighted
over the objects within a group, so that the small classes are seen (as a dataset sampled
for class balance would); parked and moving cars share a group, as do standing and walking
persons, so the number of points does not tell them apart either. With
``sampling="sensor"`` a point is kept with probability ``min(1, (r0 / range)^2)`` of its
distance to the sensor (as a LiDAR's density falls off), the kept set being topped up to
``num_points`` by further draws. Gaussian noise ``noise`` (m) is added to every point.

Items: ``points (T, N, 3)`` in time order (frame ``T-1`` is the newest), ``labels (T, N)``
int64 class ids (``CLASSES``), ``backward_flow (T, N, 3)`` the exact motion of every
point's surface point back to the previous frame (zero for static stuff; for chained-flow
grouping), ``instance (T, N)`` the object each point belongs to (-1 for the ground),
``sequence_id``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

from dataclasses import dataclass

import numpy as np
import torch

from .base import GeneratedSequences
from .geometry import rotz, surface
from ..params import dataclass_params, split_size
from ..pipeline.wrappers import LastFrames

CLASSES = (
    "ground", "building", "pole", "vegetation",
    "parked_car", "moving_car", "standing_person", "walking_person",
)
#: pairs of classes that share a shape and differ only by motion
MOTION_PAIRS = ((4, 5), (6, 7))


@dataclass(frozen=True)
class SegSceneConfig:
    num_frames: int = 3
    num_points: int = 2048
    extent: float = 24.0
    shares: tuple[float, ...] = (0.2, 0.2, 0.08, 0.12, 0.25, 0.15)
    noise: float = 0.02
    sampling: str = "uniform"  # or "sensor"
    sensor_r0: float = 6.0


def _bumpy_blob(rng: np.random.Generator, radii: np.ndarray, n: int, phases: np.ndarray) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    bump = 1 + 0.15 * np.sin(3 * d[:, 0] + phases[0]) * np.sin(4 * d[:, 1] + phases[1]) + 0.1 * np.sin(5 * d[:, 2] + phases[2])
    return d * radii * bump[:, None]


class _Part:
    """A primitive in an object's body frame: shape, size, offset."""

    def __init__(self, shape: str, size, offset=(0.0, 0.0, 0.0)):
        self.shape, self.size, self.offset = shape, np.asarray(size, dtype=np.float64), np.asarray(offset, dtype=np.float64)

    def area(self) -> float:
        from .geometry import area

        if self.shape == "blob":
            a, b, c = self.size
            p = 1.6075
            return 4 * np.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3) ** (1 / p)
        return float(area(self.shape, self.size))


class _Object:
    def __init__(self, label: int, parts: list[_Part], centre, yaw: float, velocity=(0.0, 0.0), yaw_rate: float = 0.0,
                 phases=None):
        self.label, self.parts = label, parts
        self.centre, self.yaw = np.asarray(centre, dtype=np.float64), float(yaw)
        self.velocity, self.yaw_rate = np.asarray(velocity, dtype=np.float64), float(yaw_rate)
        self.phases = phases
        self.areas = np.array([p.area() for p in parts])

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(rotation (3, 3), translation (3,)) at frame t."""
        c = self.centre + np.array([*(self.velocity * t), 0.0])
        return rotz(np.asarray(self.yaw + self.yaw_rate * t)), c

    def sample_body(self, rng: np.random.Generator, n: int) -> np.ndarray:
        counts = rng.multinomial(n, self.areas / self.areas.sum())
        out = []
        for part, c in zip(self.parts, counts):
            if not c:
                continue
            if part.shape == "blob":
                pts = _bumpy_blob(rng, part.size, int(c), self.phases)
            else:
                pts = surface(rng, part.shape, part.size, int(c))
            out.append(pts + part.offset)
        return np.concatenate(out) if out else np.zeros((0, 3))

    def place(self, body: np.ndarray, t: float) -> np.ndarray:
        rot, c = self.pose(t)
        return body @ rot.T + c


def _car(rng):
    L, W, H = rng.uniform(3.8, 4.8), rng.uniform(1.7, 2.0), rng.uniform(0.9, 1.1)
    cab = (L * rng.uniform(0.45, 0.6), W * 0.9, rng.uniform(0.5, 0.7))
    return [_Part("box", (L, W, H), (0, 0, 0.25 + H / 2)), _Part("box", cab, (-0.1 * L, 0, 0.25 + H + cab[2] / 2))]


def _person(rng):
    h = rng.uniform(1.55, 1.9)
    legs, torso = 0.48 * h, 0.34 * h
    return [
        _Part("cylinder", (0.3, 0.3, legs), (0, 0, legs / 2)),
        _Part("cylinder", (0.42, 0.42, torso), (0, 0, legs + torso / 2)),
        _Part("sphere", (0.22, 0.22, 0.22), (0, 0, legs + torso + 0.13)),
    ]


def _scene(rng: np.random.Generator, cfg: SegSceneConfig) -> list[_Object]:
    half = cfg.extent / 2
    objs: list[_Object] = []
    for k in range(int(rng.integers(2, 5))):  # buildings along the borders
        side = k % 4
        length, depth, height = rng.uniform(6, 14), rng.uniform(3, 6), rng.uniform(4, 9)
        along = rng.uniform(-half + length / 2, half - length / 2)
        off = half - depth / 2
        centre, yaw = [(along, off), (off, along), (along, -off), (-off, along)][side], [0.0, np.pi / 2, 0.0, np.pi / 2][side]
        objs.append(_Object(1, [_Part("box", (length, depth, height), (0, 0, height / 2))], (*centre, 0.0), yaw))
    for _ in range(int(rng.integers(3, 7))):
        h, r = rng.uniform(3, 5), rng.uniform(0.2, 0.3)
        objs.append(_Object(2, [_Part("cylinder", (r, r, h), (0, 0, h / 2))], (*rng.uniform(-half * 0.8, half * 0.8, 2), 0.0), 0.0))
    for _ in range(int(rng.integers(3, 7))):
        radii = rng.uniform(0.7, 1.6, 3)
        objs.append(_Object(3, [_Part("blob", radii, (0, 0, radii[2] + rng.uniform(0, 1.5)))],
                            (*rng.uniform(-half * 0.8, half * 0.8, 2), 0.0), rng.uniform(0, 2 * np.pi),
                            phases=rng.uniform(0, 2 * np.pi, 3)))
    for _ in range(int(rng.integers(4, 9))):
        moving = bool(rng.integers(0, 2))
        yaw = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(0.4, 1.2) if moving else 0.0
        yaw_rate = rng.uniform(-0.03, 0.03) if moving else 0.0
        objs.append(_Object(5 if moving else 4, _car(rng), (*rng.uniform(-half * 0.7, half * 0.7, 2), 0.0), yaw,
                            (speed * np.cos(yaw), speed * np.sin(yaw)), yaw_rate))
    for _ in range(int(rng.integers(4, 9))):
        walking = bool(rng.integers(0, 2))
        yaw = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(0.1, 0.25) if walking else 0.0
        objs.append(_Object(7 if walking else 6, _person(rng), (*rng.uniform(-half * 0.8, half * 0.8, 2), 0.0), yaw,
                            (speed * np.cos(yaw), speed * np.sin(yaw))))
    return objs


_GROUP = {1: 1, 2: 2, 3: 3, 4: 4, 5: 4, 6: 5, 7: 5}


def make_seg_sequence(seed: int, cfg: SegSceneConfig = SegSceneConfig()) -> dict[str, torch.Tensor]:
    """One sequence: ``points (T, N, 3)`` float32, ``labels (T, N)`` int64,
    ``backward_flow (T, N, 3)`` float32 (see the module docstring)."""
    if cfg.sampling not in ("uniform", "sensor"):
        raise ValueError(f"sampling must be 'uniform' or 'sensor', got {cfg.sampling!r}")
    if len(cfg.shares) != 6 or min(cfg.shares) < 0 or sum(cfg.shares) <= 0:
        raise ValueError(f"shares must be 6 non-negative numbers (ground, buildings, poles, vegetation, cars, persons), got {cfg.shares}")
    rng = np.random.Generator(np.random.PCG64(seed))
    T, N, half = cfg.num_frames, cfg.num_points, cfg.extent / 2
    objs = _scene(rng, cfg)
    shares = np.asarray(cfg.shares, dtype=np.float64) / sum(cfg.shares)
    points = np.zeros((T, N, 3))
    labels = np.zeros((T, N), dtype=np.int64)
    inst = np.full((T, N), -1, dtype=np.int64)
    bflow = np.zeros((T, N, 3))

    def draw(f: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n candidate points of frame f (before sensor thinning)."""
        visible = [o for o in objs if np.abs(o.pose(f)[1][:2]).max() < half]
        groups = {g: [o for o in visible if _GROUP[o.label] == g] for g in range(1, 6)}
        w = np.array([shares[0]] + [shares[g] if groups[g] else 0.0 for g in range(1, 6)])
        counts = rng.multinomial(n, w / w.sum())
        P, Lb, F, I = [], [], [], []
        g0 = int(counts[0])
        P.append(np.concatenate([rng.uniform(-half, half, (g0, 2)), np.zeros((g0, 1))], 1))
        Lb.append(np.zeros(g0, dtype=np.int64))
        F.append(np.zeros((g0, 3)))
        I.append(np.full(g0, -1, dtype=np.int64))
        for g in range(1, 6):
            if not counts[g]:
                continue
            areas = np.array([o.areas.sum() for o in groups[g]])
            per = rng.multinomial(int(counts[g]), areas / areas.sum())
            for o, c in zip(groups[g], per):
                if not c:
                    continue
                b = o.sample_body(rng, int(c))
                now = o.place(b, f)
                P.append(now)
                Lb.append(np.full(len(b), o.label, dtype=np.int64))
                F.append(o.place(b, f - 1) - now)
                I.append(np.full(len(b), objs.index(o), dtype=np.int64))
        return np.concatenate(P), np.concatenate(Lb), np.concatenate(F), np.concatenate(I)

    for f in range(T):
        if cfg.sampling == "uniform":
            p, lb, fl, ins = draw(f, N)
        else:
            sensor = np.array([0.0, 0.0, 1.8])
            keep_p, keep_l, keep_f, keep_i, have = [], [], [], [], 0
            for _ in range(64):
                p, lb, fl, ins = draw(f, 2 * N)
                rr = np.linalg.norm(p - sensor, axis=1)
                keep = rng.uniform(0, 1, len(p)) < np.minimum(1.0, (cfg.sensor_r0 / np.maximum(rr, 1e-6)) ** 2)
                keep_p.append(p[keep]), keep_l.append(lb[keep]), keep_f.append(fl[keep]), keep_i.append(ins[keep])
                have += int(keep.sum())
                if have >= N:
                    break
            p, lb, fl, ins = (np.concatenate(x)[:N] for x in (keep_p, keep_l, keep_f, keep_i))
            if len(p) < N:
                raise RuntimeError("sensor sampling could not draw enough points; raise sensor_r0")
        perm = rng.permutation(N)
        points[f], labels[f], bflow[f], inst[f] = p[perm], lb[perm], fl[perm], ins[perm]
    observed = points + rng.normal(0, cfg.noise, points.shape) if cfg.noise > 0 else points
    return {
        "points": torch.from_numpy(observed.astype(np.float32)),
        "labels": torch.from_numpy(labels),
        "backward_flow": torch.from_numpy(bflow.astype(np.float32)),
        "instance": torch.from_numpy(inst),
    }


class SyntheticSeg(GeneratedSequences):
    """``split`` in {"train", "val", "test"}; item ``i`` is ``make_seg_sequence`` of a seed
    derived from ``(seed, split, i)``, with a ``sequence_id``; made on demand."""

    generator_modules = ("meteornet.data.generated.geometry",)

    classes = CLASSES

    def __init__(self, split: str, num_sequences: int, seed: int = 0, config: SegSceneConfig = SegSceneConfig()):
        super().__init__(split, num_sequences, seed, config)

    def check(self, num_sequences: int, config: SegSceneConfig) -> None:
        super().check(num_sequences, config)
        if config.num_frames < 1:
            raise ValueError(f"num_frames must be >= 1, got {config.num_frames}")

    def make(self, index: int) -> dict[str, torch.Tensor]:
        return make_seg_sequence(self.item_seed(index), self.config)


# ----------------------------------------------------------------------------- builder


def build_synthetic_seg(cfg: "DataConfig", split: str, num_frames: int):
    """The ``synthetic_seg`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .synthetic_seg import SegSceneConfig, SyntheticSeg

    params = {"num_frames": num_frames, **cfg.params}
    ds = SyntheticSeg(split, split_size(cfg, split), cfg.data_seed, dataclass_params(SegSceneConfig, params, cfg.name))
    return LastFrames(ds, num_frames)
