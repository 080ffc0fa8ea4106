"""A street drawn from a seed (:func:`street`), its things built as meshes in their body frames
(x forward, y left, z up from the ground; metres).

Layout across the street (y): two 3.5 m lanes at y = -1.75 (the ego's, heading +x) and
+1.75 (oncoming), parking strips out to |y| = 5, raised sidewalks (0.15 m) from 5 to 8 m,
fences on some stretches at 8.3 m, buildings from 9 m out. Sizes and speeds: cars 3.9-4.9 m
long, 5-15 m/s in the lanes; cyclists 3-7 m/s near the lane edge; pedestrians 1.55-1.9 m tall
walking 0.9-1.7 m/s along the sidewalks (40 % stand); the ego drives 5-15 m/s. Albedos: asphalt
0.12, markings 0.8, sign plates 0.9 (retro-reflective), glass and tyres 0.05-0.1 (few returns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Actor, Scene, _actor, _box, _cyl, _ico, _part


@dataclass(frozen=True)
class StreetConfig:
    length: float = 160.0  # metres of street along x, the ego starting a quarter in
    ego_speed: tuple[float, float] = (5.0, 15.0)
    cars_per_100m: tuple[int, int] = (8, 14)  # moving and parked together
    moving_car_share: float = 0.5
    pedestrians_per_100m: tuple[int, int] = (6, 14)
    walking_share: float = 0.6
    cyclists_per_100m: tuple[int, int] = (1, 4)


def _car(rng):
    L, W = rng.uniform(3.9, 4.9), rng.uniform(1.7, 1.9)
    paint = rng.uniform(0.15, 0.8)
    parts = [_part(_box((L, W, 0.75), (0, 0, 0.3 + 0.375)), "car", paint),
             _part(_box((L * 0.5, W - 0.12, 0.55), (-0.1 * L, 0, 1.05 + 0.275)), "car", 0.08)]  # glass cabin
    for sx in (-0.32, 0.32):
        for sy in (-1, 1):
            parts.append(_part(_cyl(0.33, 0.22, (sx * L, sy * (W / 2 - 0.1), 0.33), sections=12, axis="y"), "car", 0.05))
    return parts


def _person(rng):
    h = rng.uniform(1.55, 1.9)
    s = h / 1.75
    a = rng.uniform(0.25, 0.6)
    return [_part(_cyl(0.14 * s, 0.85 * s, (0, 0, 0.425 * s)), "pedestrian", a),
            _part(_cyl(0.2 * s, 0.65 * s, (0, 0, 1.175 * s)), "pedestrian", a),
            _part(_ico(0.11 * s, (0, 0, 1.63 * s)), "pedestrian", 0.4)]


def _cyclist(rng):
    parts = [_part(_box((1.1, 0.06, 0.5), (0, 0, 0.6)), "bicycle", 0.4)]
    for sx in (-0.55, 0.55):
        parts.append(_part(_cyl(0.34, 0.04, (sx, 0, 0.34), sections=16, axis="y"), "bicycle", 0.1))
    parts += [_part(_cyl(0.18, 0.65, (0, 0, 1.2)), "bicycle", rng.uniform(0.25, 0.6)),  # the rider
              _part(_ico(0.11, (0.1, 0, 1.65)), "bicycle", 0.4)]
    return parts


def _tree(rng):
    trunk = rng.uniform(1.8, 3.0)
    r = rng.uniform(1.3, 2.6)
    return [_part(_cyl(0.15, trunk, (0, 0, trunk / 2), sections=8), "vegetation", 0.3),
            _part(_ico(r, (0, 0, trunk + 0.8 * r), subdivisions=2, rng=rng, bump=0.15), "vegetation", 0.5)]


def _building(rng, length, depth, facing):
    """A block whose facade (towards the street, ``facing`` = -1 or +1 in y) has floors with
    cornices, pilasters, dark windows and some balconies."""
    H = rng.uniform(6, 24)
    alb = rng.uniform(0.3, 0.7)
    fy = -facing * depth / 2  # the facade's y in the body frame
    parts = [_part(_box((length, depth, H), (0, 0, H / 2)), "building", alb)]
    floors = int(H // 3)
    out = -facing  # towards the street
    for f in range(1, floors):
        parts.append(_part(_box((length, 0.25, 0.2), (0, fy + out * 0.12, 3.0 * f)), "building", alb))
    for x in np.arange(-length / 2 + 1.5, length / 2 - 1.0, 3.0):
        parts.append(_part(_box((0.35, 0.3, H), (x, fy + out * 0.15, H / 2)), "building", alb))
        for f in range(floors):
            parts.append(_part(_box((1.4, 0.04, 1.5), (x + 1.5, fy + out * 0.02, 3.0 * f + 1.6)), "building", 0.06))
            if f and rng.random() < 0.15:
                parts.append(_part(_box((2.0, 0.9, 0.12), (x + 1.5, fy + out * 0.45, 3.0 * f + 0.05)), "building", alb))
    return parts


def street(rng: np.random.Generator, cfg: StreetConfig = StreetConfig()) -> Scene:
    """A street scene drawn from ``rng``: static stuff, traffic and the ego's motion."""
    L = cfg.length
    ego, ego_x = float(rng.uniform(*cfg.ego_speed)), -L / 4
    actors: list[Actor] = []

    def add(parts, start=(0.0, 0.0, 0.0, 0.0), speed=0.0, yaw_rate=0.0):
        actors.append(_actor(parts, len(actors), start, speed, yaw_rate))

    add([_part(_box((L, 10.0, 0.1), (0, 0, -0.05)), "road", 0.12)])
    marks = [_part(_box((3.0, 0.15, 0.01), (x, 0, 0.005)), "lanemarking", 0.8) for x in np.arange(-L / 2, L / 2, 9.0)]
    marks += [_part(_box((L, 0.15, 0.01), (0, s * 3.5, 0.005)), "lanemarking", 0.8) for s in (-1, 1)]
    add(marks)
    for s in (-1, 1):
        add([_part(_box((L, 3.0, 0.15), (0, s * 6.5, 0.075)), "sidewalk", 0.35)])
        x = -L / 2
        while x < L / 2:  # buildings with gaps, fences in some gaps
            blen = rng.uniform(10, 30)
            depth = rng.uniform(8, 14)
            if rng.random() < 0.8:
                add(_building(rng, blen, depth, s), (x + blen / 2, s * (9.0 + depth / 2), 0.0, 0.0))
            elif rng.random() < 0.7:
                add([_part(_box((blen, 0.05, 1.1), (0, 0, 0.7)), "fence", 0.4)], (x + blen / 2, s * 8.3, 0.0, 0.0))
            x += blen + rng.uniform(0, 4)
        for x in np.arange(-L / 2 + rng.uniform(0, 10), L / 2, 25.0):  # street lights
            h = rng.uniform(4.5, 7.0)
            add([_part(_cyl(0.1, h, (0, 0, h / 2)), "pole", 0.4)], (x, s * 5.4, 0.15, 0.0))
        for x in rng.uniform(-L / 2, L / 2, rng.integers(4, 9)):
            add(_tree(rng), (x, s * 5.9, 0.15, 0.0))
        for x in rng.uniform(-L / 2, L / 2, rng.integers(1, 4)):
            add([_part(_cyl(0.04, 2.3, (0, 0, 1.15)), "pole", 0.4),
                 _part(_box((0.04, 0.6, 0.6), (0, 0, 2.5)), "traffic_sign", 0.9)], (x, s * 5.3, 0.15, 0.0))
        if rng.random() < 0.5:
            x = rng.uniform(-L / 4, L / 4)
            add([_part(_cyl(0.08, 3.4, (0, 0, 1.7)), "pole", 0.4),
                 _part(_box((0.3, 0.3, 0.9), (0, 0, 3.8)), "traffic_light", 0.2)], (x, s * 5.3, 0.15, 0.0))
    per = L / 100.0
    for _ in range(int(rng.integers(*cfg.cars_per_100m) * per)):
        x = rng.uniform(-L / 2 + 3, L / 2 - 3)
        if rng.random() < cfg.moving_car_share:
            s = rng.choice((-1, 1))
            if s > 0:  # oncoming
                add(_car(rng), (x, 1.75, 0.0, np.pi), rng.uniform(5, 15), rng.normal(0, 0.01))
            elif abs(x - ego_x) > 12:  # in the ego's lane: near its speed, never reaching it within seconds
                add(_car(rng), (x, -1.75, 0.0, 0.0), max(0.0, ego + rng.uniform(-2, 2)))
        else:
            s = rng.choice((-1, 1))
            add(_car(rng), (x, s * 4.1, 0.0, rng.choice((0.0, np.pi)) + rng.normal(0, 0.05)))
    for _ in range(int(rng.integers(*cfg.pedestrians_per_100m) * per)):
        s, x = rng.choice((-1, 1)), rng.uniform(-L / 2, L / 2)
        y = s * rng.uniform(5.8, 7.6)
        if rng.random() < cfg.walking_share:
            add(_person(rng), (x, y, 0.15, rng.choice((0.0, np.pi))), rng.uniform(0.9, 1.7), rng.normal(0, 0.02))
        else:
            add(_person(rng), (x, y, 0.15, rng.uniform(-np.pi, np.pi)))
    for _ in range(int(rng.integers(*cfg.cyclists_per_100m) * per)):
        s = rng.choice((-1, 1))
        add(_cyclist(rng), (rng.uniform(-L / 2, L / 2), s * 3.0, 0.0, 0.0 if s < 0 else np.pi), rng.uniform(3, 7))
    return Scene(actors, ego_start=(ego_x, -1.75, 0.0, 0.0), ego_speed=ego)
