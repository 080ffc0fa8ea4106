"""Geometry shared by the generated datasets: rotations about z and points sampled on the
surfaces of primitive shapes (with their areas, to share points out by area)."""

from __future__ import annotations

import numpy as np


def rotz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def surface(rng: np.random.Generator, shape: str, size: np.ndarray, n: int) -> np.ndarray:
    """``n`` points uniformly on the surface of a primitive centred at the origin (body frame)."""
    if shape == "box":
        hx, hy, hz = size / 2
        areas = np.array([hy * hz, hy * hz, hx * hz, hx * hz, hx * hy, hx * hy])
        face = rng.choice(6, size=n, p=areas / areas.sum())
        u, v = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
        p = np.zeros((n, 3))
        axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
        half = np.array([hx, hy, hz])
        for a in range(3):
            sel = axis == a
            others = [b for b in range(3) if b != a]
            p[sel, a] = sign[sel] * half[a]
            p[sel, others[0]] = u[sel] * half[others[0]]
            p[sel, others[1]] = v[sel] * half[others[1]]
        return p
    if shape == "sphere":
        d = rng.normal(size=(n, 3))
        return d / np.linalg.norm(d, axis=1, keepdims=True) * size[0] / 2
    r, h = size[0] / 2, size[2]
    if shape == "cylinder":
        side, cap = 2 * np.pi * r * h, np.pi * r * r
        part = rng.choice(3, size=n, p=np.array([side, cap, cap]) / (side + 2 * cap))
        ang = rng.uniform(0, 2 * np.pi, n)
        rad = np.where(part == 0, r, r * np.sqrt(rng.uniform(0, 1, n)))
        z = np.where(part == 0, rng.uniform(-h / 2, h / 2, n), np.where(part == 1, h / 2, -h / 2))
        return np.stack([rad * np.cos(ang), rad * np.sin(ang), z], 1)
    # cone: apex up, base disc at -h/2
    slant = np.sqrt(r * r + h * h)
    side, base = np.pi * r * slant, np.pi * r * r
    part = rng.choice(2, size=n, p=np.array([side, base]) / (side + base))
    ang = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(rng.uniform(0, 1, n))  # area-uniform along the slant
    rad = np.where(part == 0, r * s, r * np.sqrt(rng.uniform(0, 1, n)))
    z = np.where(part == 0, h / 2 - h * s, -h / 2)
    return np.stack([rad * np.cos(ang), rad * np.sin(ang), z], 1)


def area(shape: str, size: np.ndarray) -> float:
    if shape == "box":
        x, y, z = size
        return 2 * (x * y + y * z + x * z)
    if shape == "sphere":
        return np.pi * size[0] ** 2
    r, h = size[0] / 2, size[2]
    if shape == "cylinder":
        return 2 * np.pi * r * h + 2 * np.pi * r * r
    return np.pi * r * np.sqrt(r * r + h * h) + np.pi * r * r
