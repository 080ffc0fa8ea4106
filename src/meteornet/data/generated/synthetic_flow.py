"""Embedded scene-flow data: rigid objects moving over a ground plane, sampled anew in
every frame (no point recurs, as with a real sensor).

Every sequence is generated from ``(seed, split, index)`` alone, so any item can be made
on demand, in any order, by any worker. A scene has:

* a static ground over the view, ``extent x extent`` metres: a plane (``z = 0``), or with
  ``terrain > 0`` a height field of Gaussian bumps (up to ``terrain`` m) fixed in the world;
* ``num_objects`` rigid objects (box, cylinder, sphere, cone, sizes in ``size_range`` m;
  with ``parts`` a compound of that many primitives rigidly attached), each with a smooth
  motion: a start pose, a velocity (up to ``max_speed`` m per frame) and an acceleration,
  a yaw rate (up to ``max_yaw`` rad per frame) and a yaw acceleration;
* optionally a moving sensor (``ego_speed``, ``ego_yaw`` per frame): every frame is seen in
  its own sensor coordinates, so static points move too (FlyingThings3D's and KITTI's flow);
* ``num_points`` points per frame, drawn from the visible surfaces (area-weighted, the
  ground taking ``ground_share`` of them), with Gaussian noise ``noise`` (m) added to the
  observed positions; surfaces outside the view contribute nothing; ``resample=False``
  observes the same surface points in every frame.

The defaults are the scenes of earlier versions; the flow presets choose their own (see
``docs/scene_flow.md``). Frames are in time order ``0..T-1``. The ground truth is the flow of
the points of the reference frame ``T-2`` to frame ``T-1``: the next position of the body
point ``b`` that was sampled minus its position, both in the sensor coordinates of their
frames (the motion of the surface itself, not of the noise);
``mask`` is False for points whose next position leaves the view. This matches
:class:`meteornet.models.SceneFlowNet`'s convention (T = 2 is FlowNet3D's frame 1 -> 2).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

from dataclasses import dataclass

import numpy as np
import torch

from .base import GeneratedSequences
from .geometry import area, rotz, surface
from ..params import dataclass_params, split_size
from ..pipeline.wrappers import LastFrames

SHAPES = ("box", "cylinder", "sphere", "cone")


@dataclass(frozen=True)
class FlowSceneConfig:
    num_frames: int = 4
    num_points: int = 2048
    num_objects: tuple[int, int] = (3, 6)
    extent: float = 20.0
    size_range: tuple[float, float] = (0.5, 3.0)
    max_speed: float = 1.0
    max_accel: float = 0.1
    max_yaw: float = 0.15
    ground: bool = True
    ground_share: float = 0.3
    noise: float = 0.01
    resample: bool = True
    ego_speed: float = 0.0
    ego_yaw: float = 0.0
    parts: tuple[int, int] = (1, 1)
    part_scale: tuple[float, float] = (0.3, 0.7)
    terrain: float = 0.0


def make_flow_sequence(seed: int, cfg: FlowSceneConfig = FlowSceneConfig()) -> dict[str, torch.Tensor]:
    """One sequence: ``points (T, N, 3)`` float32, ``flow (N, 3)`` and ``mask (N,)`` for
    frame ``T-2``, ``backward_flow (T, N, 3)`` every point's exact motion back to the
    previous frame (for chained-flow grouping; frame ``T-1``'s is the inverse of the
    target, so the scene-flow task zeroes it before the model sees it), ``object_id (T,
    N)`` int64 (-1 = ground), ``body (T, N, 3)`` the sampled body-frame points (float64,
    for tests).

    Coordinates are the sensor's: with ``ego_speed`` / ``ego_yaw`` the sensor moves (a
    random heading, up to ``ego_speed`` m and ``ego_yaw`` rad per frame, constant over the
    sequence), every frame is seen in its own sensor frame, and the flow of a static point
    is the sensor's motion seen from the points (FlyingThings3D's and KITTI's convention:
    ``flow = p_next (in frame T-1's coordinates) - p (in frame T-2's)``). With
    ``resample=False`` every frame observes the same surface points (those drawn for the
    reference frame), so exact correspondences exist; noise is still drawn per frame."""
    rng = np.random.Generator(np.random.PCG64(seed))
    T, N, half = cfg.num_frames, cfg.num_points, cfg.extent / 2
    K = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
    shapes = [SHAPES[i] for i in rng.integers(0, len(SHAPES), K)]
    sizes = rng.uniform(cfg.size_range[0], cfg.size_range[1], (K, 3))
    for k, s in enumerate(shapes):
        if s in ("sphere", "cylinder", "cone"):
            sizes[k, 1] = sizes[k, 0]
        if s == "sphere":
            sizes[k, 2] = sizes[k, 0]
    centre0 = np.concatenate([rng.uniform(-half * 0.8, half * 0.8, (K, 2)), sizes[:, 2:3] / 2], 1)
    speed = rng.uniform(0, cfg.max_speed, K)
    heading = rng.uniform(0, 2 * np.pi, K)
    vel = np.stack([speed * np.cos(heading), speed * np.sin(heading), np.zeros(K)], 1)
    acc = np.concatenate([rng.uniform(-cfg.max_accel, cfg.max_accel, (K, 2)), np.zeros((K, 1))], 1)
    yaw0 = rng.uniform(0, 2 * np.pi, K)
    yaw_rate = rng.uniform(-cfg.max_yaw, cfg.max_yaw, K)
    yaw_acc = rng.uniform(-cfg.max_yaw / 10, cfg.max_yaw / 10, K)
    t = np.arange(T, dtype=np.float64)
    ref = T - 2
    centres = centre0[:, None] + vel[:, None] * t[None, :, None] + 0.5 * acc[:, None] * t[None, :, None] ** 2  # (K, T, 3)
    rots = rotz(yaw0[:, None] + yaw_rate[:, None] * t + 0.5 * yaw_acc[:, None] * t**2)  # (K, T, 3, 3)
    # compound objects: part 0 is the primitive above, parts 1.. smaller primitives rigidly attached
    # at random points of its bounding box (corners and edges that make correspondences unambiguous)
    part_list = [[(shapes[k], sizes[k], np.zeros(3))] for k in range(K)]
    if cfg.parts[1] > 1:
        for k in range(K):
            for _ in range(int(rng.integers(cfg.parts[0], cfg.parts[1] + 1)) - 1):
                ps = SHAPES[int(rng.integers(0, len(SHAPES)))]
                psize = sizes[k] * rng.uniform(cfg.part_scale[0], cfg.part_scale[1], 3)
                if ps in ("sphere", "cylinder", "cone"):
                    psize[1] = psize[0]
                if ps == "sphere":
                    psize[2] = psize[0]
                part_list[k].append((ps, psize, sizes[k] * rng.uniform(-0.5, 0.5, 3)))
    part_areas = [np.array([area(ps, pz) for ps, pz, _ in pl]) for pl in part_list]
    areas = np.array([a.sum() for a in part_areas])
    # terrain: a height field fixed in the world, a sum of Gaussian bumps (one per 4 m^2)
    if cfg.terrain > 0:
        reach = half * 1.5 + cfg.ego_speed * T
        nb = max(1, int(round((2 * reach) ** 2 / 4)))
        b_xy = rng.uniform(-reach, reach, (nb, 2))
        b_w = rng.uniform(0.3, 1.0, nb)
        b_h = rng.uniform(-1.0, 1.0, nb) * cfg.terrain

        def height(xy: np.ndarray) -> np.ndarray:
            d2 = ((xy[:, None, :] - b_xy[None]) ** 2).sum(-1)
            return (b_h * np.exp(-d2 / (2 * b_w**2))).sum(-1)
    else:
        def height(xy: np.ndarray) -> np.ndarray:
            return np.zeros(len(xy))

    def sample_object(k: int, n: int) -> np.ndarray:
        if len(part_list[k]) == 1:
            return surface(rng, shapes[k], sizes[k], n)
        a = part_areas[k]
        cnt = rng.multinomial(n, a / a.sum())
        return np.concatenate([surface(rng, ps, pz, int(c)) + off for (ps, pz, off), c in zip(part_list[k], cnt)])
    # the sensor: at the origin in the reference frame, moving at a constant velocity and yaw rate
    e_speed, e_head = rng.uniform(0, cfg.ego_speed), rng.uniform(0, 2 * np.pi)
    e_vel = np.array([e_speed * np.cos(e_head), e_speed * np.sin(e_head), 0.0])
    e_yaw = rng.uniform(-cfg.ego_yaw, cfg.ego_yaw)
    e_pos = e_vel[None] * (t - ref)[:, None]  # (T, 3) sensor position in the world
    e_rot = rotz(e_yaw * (t - ref))  # (T, 3, 3) sensor -> world

    def pose(k: int, f: int, b: np.ndarray) -> np.ndarray:  # body -> world
        return b @ rots[k, f].T + centres[k, f]

    def seen(f: int, w: np.ndarray) -> np.ndarray:  # world -> sensor of frame f
        return (w - e_pos[f]) @ e_rot[f]

    def draw(f: int) -> tuple[np.ndarray, np.ndarray]:
        """Body points (ground: world points) and object ids of one frame's sample."""
        body, obj = np.zeros((N, 3)), np.full(N, -1, dtype=np.int64)
        visible = np.abs(seen(f, centres[:, f])[:, :2]).max(1) < half  # an object outside the view is not seen
        n_ground = int(round(N * cfg.ground_share)) if cfg.ground else 0
        if not visible.any():
            n_ground = N
        w = areas * visible
        counts = rng.multinomial(N - n_ground, w / w.sum()) if w.sum() > 0 else np.zeros(K, dtype=np.int64)
        start = 0
        if n_ground:  # uniform over the view, fixed in the world
            g = np.concatenate([rng.uniform(-half, half, (n_ground, 2)), np.zeros((n_ground, 1))], 1)
            g = g @ e_rot[f].T + e_pos[f]
            g[:, 2] = height(g[:, :2])
            body[:n_ground] = g
            start = n_ground
        for k in range(K):
            c = int(counts[k])
            if c:
                body[start : start + c] = sample_object(k, c)
                obj[start : start + c] = k
                start += c
        perm = rng.permutation(N)  # no meaning in the point order
        return body[perm], obj[perm]

    def place(f: int, body: np.ndarray, obj: np.ndarray) -> np.ndarray:
        """World positions of the sampled points at frame f."""
        out = body.copy()
        for k in range(K):
            sel = obj == k
            out[sel] = pose(k, f, body[sel])
        return out

    body = np.zeros((T, N, 3))
    obj = np.full((T, N), -1, dtype=np.int64)
    if cfg.resample:
        for f in range(T):
            body[f], obj[f] = draw(f)
    else:
        b, o = draw(ref)
        body[:], obj[:] = b, o
    points = np.stack([seen(f, place(f, body[f], obj[f])) for f in range(T)])
    nxt = seen(ref + 1, place(ref + 1, body[ref], obj[ref]))
    flow = nxt - points[ref]
    bflow = np.zeros((T, N, 3))  # every point's motion back to the previous frame (frame 0: none)
    for f in range(1, T):
        bflow[f] = seen(f - 1, place(f - 1, body[f], obj[f])) - points[f]
    mask = np.abs(nxt[:, :2]).max(1) < half
    observed = points + rng.normal(0, cfg.noise, points.shape) if cfg.noise > 0 else points
    return {
        "points": torch.from_numpy(observed.astype(np.float32)),
        "flow": torch.from_numpy(flow.astype(np.float32)),
        "mask": torch.from_numpy(mask),
        "backward_flow": torch.from_numpy(bflow.astype(np.float32)),
        "object_id": torch.from_numpy(obj),
        "body": torch.from_numpy(body),
    }


class SyntheticFlow(GeneratedSequences):
    """``split`` in {"train", "val", "test"}; item ``i`` is ``make_flow_sequence`` of a
    seed derived from ``(seed, split, i)``, with a ``sequence_id``. Items are made on
    demand (a few ms each) and never cached."""

    generator_modules = ("meteornet.data.generated.geometry",)

    protocol = "synthetic (every frame sampled anew, exact surface motion, mask = stays in view)"

    def __init__(self, split: str, num_sequences: int, seed: int = 0, config: FlowSceneConfig = FlowSceneConfig()):
        super().__init__(split, num_sequences, seed, config)

    def check(self, num_sequences: int, config: FlowSceneConfig) -> None:
        super().check(num_sequences, config)
        if config.num_frames < 2:
            raise ValueError(f"scene flow needs num_frames >= 2, got {config.num_frames}")

    def make(self, index: int) -> dict[str, torch.Tensor]:
        item = make_flow_sequence(self.item_seed(index), self.config)
        item.pop("body")
        return item


# ----------------------------------------------------------------------------- builder


def build_synthetic_flow(cfg: "DataConfig", split: str, num_frames: int):
    """The ``synthetic_flow`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .synthetic_flow import FlowSceneConfig, SyntheticFlow

    params = {"num_frames": num_frames, **cfg.params}
    ds = SyntheticFlow(split, split_size(cfg, split), cfg.data_seed, dataclass_params(FlowSceneConfig, params, cfg.name))
    return LastFrames(ds, num_frames)
