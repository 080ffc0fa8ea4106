"""Casting a spinning LiDAR's rays into a triangle mesh: first hits with Embree (``embreex``,
through trimesh's ray intersector), range noise, missing returns and intensity.

The return model: a surface of albedo ``a`` at range ``r`` hit at incidence ``theta`` sends
back power ``P = a cos(theta) (D / r)^2`` relative to the detection threshold, ``D`` being the
sensor's ``detect_range``; the return is detected when ``P exp(0.35 z) > 1`` for a standard
normal ``z`` (log-normal fading), so a white wall seen head-on is detected half the time at
``D`` and dark or glancing surfaces fade out sooner, as in real scans. Returns outside
``[min_range, max_range]`` are dropped. Intensity is ``a cos(theta)`` in [0, 1], a
reflectance as KITTI's Velodyne reports it. Range noise is Gaussian along the ray.

Without embreex, trimesh's NumPy intersector (over rtree's index) finds the same first hits, far slower
(:func:`engine` says which one runs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sensors import Sensor

#: sigma of the log-normal fading of the returned power
FADING = 0.35


def engine() -> str:
    """``"embree"`` when embreex is installed, else ``"numpy"`` (trimesh's own intersector)."""
    try:
        import embreex  # noqa: F401
    except ImportError:
        return "numpy"
    return "embree"


def _intersector(mesh, which: str):
    if which == "embree":
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    elif which == "numpy":
        from trimesh.ray.ray_triangle import RayMeshIntersector
    else:
        raise ValueError(f"ray engine must be 'auto', 'embree' or 'numpy', got {which!r}")
    return RayMeshIntersector(mesh)


class Target:
    """A mesh and its ray intersector (the BVH), built once and cast into many times."""

    def __init__(self, mesh, which: str = "auto"):
        self.mesh = mesh
        self.rays = _intersector(mesh, engine() if which == "auto" else which)

    def first_hits(self, origins: np.ndarray, dirs: np.ndarray):
        """(face, ray, location, distance) of every ray that hits, ordered by ray."""
        tri, ray, loc = self.rays.intersects_id(origins, dirs, multiple_hits=False, return_locations=True)
        order = np.argsort(ray, kind="stable")
        tri, ray, loc = tri[order], ray[order], loc[order]
        return tri, ray, loc, np.linalg.norm(loc - origins[ray], axis=1)


def _nearest(targets: list[Target], origins, dirs):
    """First hits over several meshes: the nearest per ray; faces numbered over the meshes in
    order (the first mesh's faces, then the second's, ...)."""
    tri, ray, loc, dist, base = [], [], [], [], 0
    for t in targets:
        a, b, c, d = t.first_hits(origins, dirs)
        tri.append(a + base), ray.append(b), loc.append(c), dist.append(d)
        base += len(t.mesh.faces)
    tri, ray, loc, dist = (np.concatenate(x) for x in (tri, ray, loc, dist))
    if len(targets) > 1:  # per ray, the hit of least distance
        order = np.lexsort((dist, ray))
        tri, ray, loc, dist = tri[order], ray[order], loc[order], dist[order]
        first = np.r_[True, ray[1:] != ray[:-1]]
        tri, ray, loc, dist = tri[first], ray[first], loc[first], dist[first]
    return tri, ray, loc, dist


@dataclass
class Scan:
    """One revolution's returns, in the sensor frame at each point's firing time."""

    points: np.ndarray  # (n, 3) float32
    ring: np.ndarray  # (n,) int16, 0 = highest beam
    column: np.ndarray  # (n,) int32
    time: np.ndarray  # (n,) float64 seconds after the revolution's start
    face: np.ndarray  # (n,) int64 triangle hit
    range: np.ndarray  # (n,) float32 measured range (with noise)
    intensity: np.ndarray  # (n,) float32 in [0, 1]
    world: np.ndarray  # (n, 3) float64 the surface point hit, in the world frame (no noise)

    def __len__(self) -> int:
        return len(self.points)


def _poses(pose, columns: int) -> np.ndarray:
    p = np.asarray(np.eye(4) if pose is None else pose, dtype=np.float64)
    if p.shape == (4, 4):
        p = np.broadcast_to(p, (columns, 4, 4))
    if p.shape != (columns, 4, 4):
        raise ValueError(f"pose must be one 4x4 sensor-to-world matrix or one per column ({columns}, 4, 4), "
                         f"got shape {p.shape}")
    return p


def cast(target, sensor: Sensor, pose=None, *, albedo=None, rng: np.random.Generator | None = None,
         noise: bool = True, dropout: bool = True, which: str = "auto", columns: slice | None = None) -> Scan:
    """The returns of one revolution of ``sensor`` in ``target``: a ``trimesh.Trimesh``, a
    :class:`Target` (its intersector kept for the next call) or a list of them (the nearest hit
    over all; faces numbered over the list in order, and ``albedo`` so).

    ``pose``: the sensor-to-world 4x4 matrix, or one per column for a sensor moving during the
    sweep (each column then fires from its own pose: the rolling-shutter distortion of real
    scans). ``albedo``: per face, in [0, 1] (default 0.5 everywhere). ``noise`` / ``dropout``
    switch off the range noise and the missing returns (exact geometry, for tests).
    ``columns``: cast only these columns of the revolution (a ``slice``; ``pose`` then has one
    matrix per selected column, or one for all)."""
    rng = np.random.default_rng(0) if rng is None else rng
    targets = [t if isinstance(t, Target) else Target(t, which) for t in (target if isinstance(target, list) else [target])]
    nf = sum(len(t.mesh.faces) for t in targets)
    alb = np.full(nf, 0.5) if albedo is None else np.asarray(albedo, dtype=np.float64)
    if alb.shape != (nf,) or not np.all((alb >= 0) & (alb <= 1)):
        raise ValueError(f"albedo must hold one value in [0, 1] per face ({nf}), got shape {alb.shape}")
    cols = np.arange(sensor.columns)[columns if columns is not None else slice(None)]
    if len(cols) == 0:
        raise ValueError(f"columns {columns} selects none of the sensor's {sensor.columns} columns")
    R, C = sensor.rings, len(cols)
    poses = _poses(pose, C)
    local = sensor.directions()[:, cols]  # (R, C, 3)
    dirs = np.einsum("cij,rcj->rci", poses[:, :3, :3], local).reshape(-1, 3)
    origins = np.broadcast_to(poses[None, :, :3, 3], (R, C, 3)).reshape(-1, 3)
    tri, ray, loc, true_range = _nearest(targets, origins, dirs)
    normals = np.concatenate([t.mesh.face_normals for t in targets])[tri]
    cos_inc = np.clip(np.abs(np.einsum("ij,ij->i", normals, dirs[ray])), 0.0, 1.0)
    a = alb[tri]
    keep = (true_range >= sensor.min_range) & (true_range <= sensor.max_range)
    if dropout:
        power = a * cos_inc * (sensor.detect_range / np.maximum(true_range, 1e-6)) ** 2
        keep &= power * np.exp(FADING * rng.standard_normal(len(ray))) > 1.0
    measured = true_range + (sensor.range_noise * rng.standard_normal(len(ray)) if noise else 0.0)
    keep &= measured > 0
    tri, ray, loc, measured, cos_inc, a = tri[keep], ray[keep], loc[keep], measured[keep], cos_inc[keep], a[keep]
    ring, column = np.divmod(ray, C)
    pts = local.reshape(-1, 3)[ray] * measured[:, None]
    column = cols[column]
    return Scan(points=pts.astype(np.float32), ring=ring.astype(np.int16), column=column.astype(np.int32),
                time=sensor.column_times()[column], face=tri.astype(np.int64), range=measured.astype(np.float32),
                intensity=np.clip(a * cos_inc, 0.0, 1.0).astype(np.float32), world=loc)
