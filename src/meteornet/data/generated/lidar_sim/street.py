"""A street drawn from a seed (:func:`street`), its things built as meshes in their body frames
(x forward, y left, z up from the ground; metres).

Layout across the street (y): two 3.5 m lanes at y = -1.75 (the ego's, heading +x) and
+1.75 (oncoming), parking strips out to |y| = 5, raised sidewalks (0.15 m) 3-5.5 m wide on each
side, fences on some stretches, buildings 0-4 m behind the sidewalk. Cross streets (0-2, at least
60 m apart): a 10 m road with 3 m sidewalks across the street out to |y| = 70 m, where the street's
buildings, sidewalks, parking, lights, trees and signs stop; lined with buildings that begin behind
the street's corner blocks; some carry a car driving away from the crossing. Sizes and speeds: cars 3.9-4.9 m
long, 5-15 m/s in the lanes; cyclists 3-7 m/s near the lane edge; pedestrians 1.55-1.9 m tall
walking 0.9-1.7 m/s along the sidewalks (40 % stand); the ego drives 5-15 m/s. Albedos: asphalt
0.2 (aged asphalt in the near infrared), markings 0.8, sign plates 0.9 (retro-reflective), glass and tyres 0.05-0.1 (few returns).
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
    sidewalk: tuple[float, float] = (3.0, 5.5)  # width (m) of each side's sidewalk
    setback: tuple[float, float] = (0.0, 4.0)  # from the sidewalk to the buildings (m)
    cross_streets: tuple[int, int] = (0, 2)  # how many, both ends included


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


def _spans(lo: float, hi: float, gaps: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """``[lo, hi]`` without the ``gaps`` (sorted, disjoint)."""
    out, a = [], lo
    for g0, g1 in gaps:
        if g0 > a:
            out.append((a, g0))
        a = max(a, g1)
    return out + ([(a, hi)] if a < hi else [])


def _clear(x: float, gaps: list[tuple[float, float]], margin: float = 1.0) -> bool:
    """Whether street furniture at ``x`` stands clear of every cross street's span."""
    return all(not g0 - margin < x < g1 + margin for g0, g1 in gaps)


def _cross_streets(rng, cfg: StreetConfig, L: float, add, fronts: dict[int, float]) -> list[tuple[float, float]]:
    """Cross streets (road, sidewalks, buildings along them, maybe a car driving away); returns
    the spans of x they take from the street's buildings and sidewalks. Their buildings begin
    behind the deepest corner block of the street's side (``fronts``: |y| of its facades)."""
    n = int(rng.integers(cfg.cross_streets[0], cfg.cross_streets[1] + 1))
    centres: list[float] = []
    for _ in range(20 * n):  # at least 60 m apart (their buildings reach 25 m each way), 20 m from the ends
        if len(centres) == n:
            break
        c = float(rng.uniform(-L / 2 + 20, L / 2 - 20))
        if all(abs(c - o) >= 60 for o in centres):
            centres.append(c)
    gaps = []
    far, width = 70.0, 10.0
    for c in sorted(centres):
        half = width / 2 + 3.0  # road and a 3 m sidewalk on each side
        gaps.append((c - half, c + half))
        for s in (-1, 1):
            add([_part(_box((width, far - 5.0, 0.1), (c, s * (5.0 + far) / 2, -0.05)), "road", 0.2)])
            add([_part(_box((3.0, far - 5.0, 0.15), (c + e * (width / 2 + 1.5), s * (5.0 + far) / 2, 0.075)), "sidewalk", 0.35)
                 for e in (-1, 1)])
            for e in (-1, 1):  # buildings along the cross street, facades towards it
                y = fronts[s] + 14.0 + rng.uniform(0, 4)  # the street's blocks are at most 14 m deep
                while y < far:
                    blen, depth = rng.uniform(10, 30), rng.uniform(8, 14)
                    if rng.random() < 0.85:
                        add(_building(rng, blen, depth, -e),
                            (c + e * (half + rng.uniform(0, 3) + depth / 2), s * (y + blen / 2), 0.0, np.pi / 2))
                    y += blen + rng.uniform(0, 4)
            if rng.random() < 0.5:  # a car on the cross street, driving away from the crossing
                add(_car(rng), (c - s * 1.75, s * rng.uniform(14, 40), 0.0, s * np.pi / 2), rng.uniform(5, 12))
    return gaps


def street(rng: np.random.Generator, cfg: StreetConfig = StreetConfig()) -> Scene:
    """A street scene drawn from ``rng``: static stuff, traffic and the ego's motion."""
    L = cfg.length
    ego, ego_x = float(rng.uniform(*cfg.ego_speed)), -L / 4
    actors: list[Actor] = []

    def add(parts, start=(0.0, 0.0, 0.0, 0.0), speed=0.0, yaw_rate=0.0):
        actors.append(_actor(parts, len(actors), start, speed, yaw_rate))

    add([_part(_box((L, 10.0, 0.1), (0, 0, -0.05)), "road", 0.2)])
    marks = [_part(_box((3.0, 0.15, 0.01), (x, 0, 0.005)), "lanemarking", 0.8) for x in np.arange(-L / 2, L / 2, 9.0)]
    marks += [_part(_box((L, 0.15, 0.01), (0, s * 3.5, 0.005)), "lanemarking", 0.8) for s in (-1, 1)]
    add(marks)
    walks = {s: float(rng.uniform(*cfg.sidewalk)) for s in (-1, 1)}
    fronts = {s: 5.0 + walks[s] + float(rng.uniform(*cfg.setback)) for s in (-1, 1)}  # |y| of the facades
    gaps = _cross_streets(rng, cfg, L, add, fronts)
    for s in (-1, 1):
        walk, front = walks[s], fronts[s]
        for a, b in _spans(-L / 2, L / 2, gaps):
            add([_part(_box((b - a, walk, 0.15), ((a + b) / 2, s * (5.0 + walk / 2), 0.075)), "sidewalk", 0.35)])
        x = -L / 2
        while x < L / 2:  # buildings with gaps, fences in some gaps; none across a cross street
            blen = rng.uniform(10, 30)
            depth = rng.uniform(8, 14)
            hit = [g for g in gaps if x < g[1] and x + blen > g[0]]
            if hit:
                x = hit[0][1]
                continue
            if rng.random() < 0.8:
                add(_building(rng, blen, depth, s), (x + blen / 2, s * (front + depth / 2), 0.0, 0.0))
            elif rng.random() < 0.7:
                add([_part(_box((blen, 0.05, 1.1), (0, 0, 0.7)), "fence", 0.4)], (x + blen / 2, s * (front - 0.7), 0.0, 0.0))
            x += blen + rng.uniform(0, 4)
        for x in np.arange(-L / 2 + rng.uniform(0, 10), L / 2, 25.0):  # street lights
            h = rng.uniform(4.5, 7.0)
            if _clear(x, gaps):
                add([_part(_cyl(0.1, h, (0, 0, h / 2)), "pole", 0.4)], (x, s * 5.4, 0.15, 0.0))
        for x in rng.uniform(-L / 2, L / 2, rng.integers(4, 9)):
            tree = _tree(rng)
            if _clear(x, gaps, 2.6):  # the widest crown
                add(tree, (x, s * 5.9, 0.15, 0.0))
        for x in rng.uniform(-L / 2, L / 2, rng.integers(1, 4)):
            if _clear(x, gaps):
                add([_part(_cyl(0.04, 2.3, (0, 0, 1.15)), "pole", 0.4),
                     _part(_box((0.04, 0.6, 0.6), (0, 0, 2.5)), "traffic_sign", 0.9)], (x, s * 5.3, 0.15, 0.0))
        if rng.random() < 0.5:
            x = rng.uniform(-L / 4, L / 4)
            if _clear(x, gaps):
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
            s, car, yaw = rng.choice((-1, 1)), _car(rng), rng.choice((0.0, np.pi)) + rng.normal(0, 0.05)
            if _clear(x, gaps, 2.5):  # half a car's length
                add(car, (x, s * 4.1, 0.0, yaw))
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
