"""Sweeps of a moving scene, with labels and exact scene flow for every return.

Frame ``f`` is the revolution that starts at ``f / rate_hz``. With ``slices = K > 1`` each
revolution is cast in K azimuth slices, the scene and the sensor placed at each slice's mid
time (the rolling shutter of a spinning sensor: a car ahead and one behind are seen 50 ms
apart at 10 Hz); ``slices = 1`` casts the whole revolution at its start time.

Every return carries the time ``t`` it was taken at, its class, instance, intensity and ring,
and three flows of its surface point ``w`` (world, at ``t``), in metres:

* ``flow``: to where that surface point is one revolution later, in the sensor frame of that
  later time, minus the point in the sensor frame at ``t`` (the scene-flow convention of the
  package's flow presets and KITTI: static points move with the ego motion);
* ``flow_static_ego``: the same with both ends in the sensor frame at ``t`` (the ego's motion
  compensated: zero on static things, an object's own motion on moving ones);
* ``backward_flow``: to where the surface point was one revolution earlier, in the sensor frame
  of that earlier time (what chained-flow grouping follows backwards).

Points (no noise in the flows: they are the motion of the surface, not of the noise) are in
the sensor frame at their own time, as a sensor's driver delivers them.
"""

from __future__ import annotations

import numpy as np

from .raycast import cast
from .scene import Scene, to_frame
from .sensors import Sensor


def sweep(scene: Scene, sensor: Sensor, frame: int, *, slices: int = 16, rng: np.random.Generator | None = None,
          noise: bool = True, dropout: bool = True) -> dict[str, np.ndarray]:
    """One revolution: ``points (n, 3)`` float32, ``intensity``, ``ring``, ``label``, ``instance``,
    ``time`` (s), ``flow``, ``flow_static_ego``, ``backward_flow`` (n, 3) float32 each, and
    ``world`` (n, 3) float64, the surface point hit, in the world at ``time``."""
    if slices < 1 or slices > sensor.columns:
        raise ValueError(f"slices must be 1 to the sensor's {sensor.columns} columns, got {slices}")
    rng = np.random.default_rng(frame) if rng is None else rng
    period = 1.0 / sensor.rate_hz
    bounds = np.linspace(0, sensor.columns, slices + 1).round().astype(int)
    labels, instances = scene.face_labels(), scene.face_instances()
    actor_of_face = scene.face_actor()
    albedo = np.concatenate([a.albedo for a in scene.actors])
    parts = []
    for k in range(slices):
        lo, hi = bounds[k], bounds[k + 1]
        t = frame * period + (0.0 if slices == 1 else (lo + hi) / 2 / sensor.columns * period)
        s = cast(scene.targets_at(t), sensor, scene.sensor_pose(t), albedo=albedo, rng=rng, noise=noise,
                 dropout=dropout, columns=slice(lo, hi))
        parts.append((t, s))
    t = np.concatenate([np.full(len(s), tk) for tk, s in parts])
    face = np.concatenate([s.face for _, s in parts])
    world = np.concatenate([s.world for _, s in parts])
    actor = actor_of_face[face]
    here = scene.sensor_pose(t)
    own = to_frame(here, world)
    nxt = scene.move(actor, world, t, t + period)
    prv = scene.move(actor, world, t, t - period)
    cat = lambda key: np.concatenate([getattr(s, key) for _, s in parts])  # noqa: E731
    return {
        "points": cat("points"), "intensity": cat("intensity"), "ring": cat("ring"),
        "label": labels[face], "instance": instances[face], "time": t,
        "flow": (to_frame(scene.sensor_pose(t + period), nxt) - own).astype(np.float32),
        "flow_static_ego": (to_frame(here, nxt) - own).astype(np.float32),
        "backward_flow": (to_frame(scene.sensor_pose(t - period), prv) - own).astype(np.float32),
        "world": world,
    }
