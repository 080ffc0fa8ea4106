"""Street scenes as triangle meshes with rigid motion: what the ray-cast LiDAR looks at.

A scene is a list of :class:`Actor` s, each a mesh in its own body frame with a class, an
instance id, an albedo and a planar motion (speed along its heading, yaw rate: constant, so
a straight line or a circular arc), plus an ego vehicle that carries the sensor with the same
kind of motion. :meth:`Scene.mesh_at` places every actor at time ``t``; the face-to-actor map
gives each return its class and instance, :meth:`Scene.move` the motion of the surface point
it hit (so exact scene flow for every point, occluded or not).

:func:`street` draws a street from a seed: a two-lane road along x with lane markings, raised
sidewalks, fences, buildings with facade relief (cornices, pilasters, balconies) and dark windows, poles, traffic
signs and lights, trees, parked and moving cars, cyclists, standing and walking pedestrians,
in the class set of SYNTHIA (:data:`CLASSES`), sizes and speeds of real ones.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

#: SYNTHIA's 12 training classes, as the segmentation task uses them
CLASSES = ("building", "road", "sidewalk", "fence", "vegetation", "pole", "car", "traffic_sign", "pedestrian",
           "bicycle", "lanemarking", "traffic_light")
C = {name: i for i, name in enumerate(CLASSES)}


def planar_pose(x: float, y: float, z: float, yaw: float, speed: float, yaw_rate: float, t) -> np.ndarray:
    """(..., 4, 4) body-to-world poses at times ``t`` of a body starting at (x, y, z) with heading
    ``yaw`` that moves at ``speed`` m/s along its heading while turning at ``yaw_rate`` rad/s."""
    t = np.asarray(t, dtype=np.float64)
    if t.size > 64:  # per-point times take few values (one per azimuth slice): compute each once
        u, inv = np.unique(t, return_inverse=True)
        if len(u) < t.size // 4:
            return planar_pose(x, y, z, yaw, speed, yaw_rate, u)[inv.reshape(t.shape)]
    h = yaw + yaw_rate * t
    if abs(yaw_rate) < 1e-9:
        dx, dy = speed * t * np.cos(yaw), speed * t * np.sin(yaw)
    else:
        dx = speed / yaw_rate * (np.sin(h) - np.sin(yaw))
        dy = speed / yaw_rate * (np.cos(yaw) - np.cos(h))
    out = np.zeros(t.shape + (4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = np.cos(h), -np.sin(h), np.sin(h), np.cos(h)
    out[..., 2, 2] = out[..., 3, 3] = 1.0
    out[..., 0, 3], out[..., 1, 3], out[..., 2, 3] = x + dx, y + dy, z
    return out


def transform(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A 4x4 rigid transform, or one (n, 4, 4) per point, applied to points ``x`` (n, 3)."""
    if T.ndim == 2:
        return x @ T[:3, :3].T + T[:3, 3]
    return np.einsum("nij,nj->ni", T[:, :3, :3], x) + T[:, :3, 3]


def to_frame(poses: np.ndarray, world: np.ndarray) -> np.ndarray:
    """World points (n, 3) in the frames of the rigid ``poses`` (frame-to-world; one 4x4 or (n, 4, 4))."""
    if poses.ndim == 2:
        return (world - poses[:3, 3]) @ poses[:3, :3]
    return np.einsum("nji,nj->ni", poses[:, :3, :3], world - poses[:, :3, 3])


@dataclass
class Actor:
    """One rigid thing: ``vertices`` / ``faces`` in its body frame, ``labels`` per face (an
    actor may hold parts of several classes: a sign's pole and plate), one instance id."""

    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    albedo: np.ndarray
    instance: int
    start: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x, y, z, yaw
    speed: float = 0.0
    yaw_rate: float = 0.0

    @property
    def moving(self) -> bool:
        return self.speed != 0.0 or self.yaw_rate != 0.0

    def pose(self, t) -> np.ndarray:
        return planar_pose(*self.start, self.speed, self.yaw_rate, t)


@dataclass
class Scene:
    actors: list[Actor]
    ego_start: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # the vehicle on the road (z = 0)
    ego_speed: float = 0.0
    ego_yaw_rate: float = 0.0
    sensor_height: float = 1.73
    _offsets: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        # static actors first: their mesh (and its ray index) is built once for all times
        self.actors = [a for a in self.actors if not a.moving] + [a for a in self.actors if a.moving]
        self._offsets = np.cumsum([0] + [len(a.faces) for a in self.actors])
        self._static_target = None

    def sensor_pose(self, t) -> np.ndarray:
        """(..., 4, 4) sensor-to-world at ``t`` (the sensor ``sensor_height`` above the ego's origin)."""
        p = planar_pose(*self.ego_start, self.ego_speed, self.ego_yaw_rate, t)
        p[..., :3, 3] += p[..., :3, 2] * self.sensor_height
        return p

    def mesh_at(self, t: float, which: str = "all"):
        """The ``trimesh.Trimesh`` of ``which`` actors ("all", "static" or "moving") at time ``t``
        (faces in actor order; static actors come first), or None when there are none."""
        import trimesh

        chosen = {"all": self.actors, "static": [a for a in self.actors if not a.moving],
                  "moving": [a for a in self.actors if a.moving]}[which]
        if not chosen:
            return None
        verts, faces, base = [], [], 0
        for a in chosen:
            P = a.pose(t) if a.moving else a.pose(0.0)
            verts.append(a.vertices @ P[:3, :3].T + P[:3, 3])
            faces.append(a.faces + base)
            base += len(a.vertices)
        return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)

    def targets_at(self, t: float) -> list:
        """Ray targets of the scene at ``t``: the static mesh (built once) and the moving one;
        their faces in the order of :meth:`face_labels`."""
        from .raycast import Target

        if self._static_target is None and any(not a.moving for a in self.actors):
            self._static_target = Target(self.mesh_at(0.0, "static"))
        moving = self.mesh_at(t, "moving")
        return [x for x in (self._static_target, None if moving is None else Target(moving)) if x is not None]

    def face_actor(self) -> np.ndarray:
        return np.repeat(np.arange(len(self.actors)), np.diff(self._offsets))

    def face_labels(self) -> np.ndarray:
        return np.concatenate([a.labels for a in self.actors])

    def face_instances(self) -> np.ndarray:
        return np.concatenate([np.full(len(a.faces), a.instance) for a in self.actors])

    def move(self, actor_ids: np.ndarray, world: np.ndarray, t0, t1) -> np.ndarray:
        """Where the surface points ``world`` (n, 3) of the actors ``actor_ids`` at times ``t0``
        are at times ``t1`` (scalars or (n,) each)."""
        out = world.copy()
        n = len(world)
        t0, t1 = np.broadcast_to(np.asarray(t0, dtype=np.float64), (n,)), np.broadcast_to(np.asarray(t1, dtype=np.float64), (n,))
        for k in np.unique(actor_ids):
            a = self.actors[k]
            if not a.moving:
                continue
            m = actor_ids == k
            P0, P1 = a.pose(t0[m]), a.pose(t1[m])
            body = np.einsum("nji,nj->ni", P0[:, :3, :3], world[m] - P0[:, :3, 3])
            out[m] = np.einsum("nij,nj->ni", P1[:, :3, :3], body) + P1[:, :3, 3]
        return out


# ---------------------------------------------------------------- building blocks


def _part(prim, label: str, albedo: float):
    """A part of an actor: a primitive's ``(vertices, faces)``, its class and albedo."""
    vertices, faces = prim
    return np.asarray(vertices, dtype=np.float64), np.asarray(faces), C[label], albedo


def _actor(parts, instance: int, start=(0.0, 0.0, 0.0, 0.0), speed=0.0, yaw_rate=0.0) -> Actor:
    verts, faces, labels, alb, base = [], [], [], [], 0
    for v, f, lab, a in parts:
        verts.append(v)
        faces.append(f + base)
        labels.append(np.full(len(f), lab))
        alb.append(np.full(len(f), a))
        base += len(v)
    return Actor(np.concatenate(verts), np.concatenate(faces), np.concatenate(labels), np.concatenate(alb), instance,
                 tuple(float(s) for s in start), float(speed), float(yaw_rate))


@functools.lru_cache(maxsize=None)
def _template(kind: str, detail: int):
    """Unit primitives made once by trimesh: a box of side 1, a cylinder of radius 1 and height 1
    (``detail`` sections), an icosphere of radius 1 (``detail`` subdivisions); centred at 0."""
    import trimesh

    m = {"box": lambda: trimesh.creation.box((1.0, 1.0, 1.0)),
         "cylinder": lambda: trimesh.creation.cylinder(1.0, 1.0, sections=detail),
         "sphere": lambda: trimesh.creation.icosphere(detail, 1.0)}[kind]()
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    v.flags.writeable = f.flags.writeable = False
    return v, f


def _box(size, centre):
    v, f = _template("box", 0)
    return v * np.asarray(size, dtype=np.float64) + np.asarray(centre, dtype=np.float64), f


def _cyl(radius, height, centre, sections=10, axis="z"):
    """A cylinder along ``axis`` ("z", or "y" for wheels)."""
    v, f = _template("cylinder", sections)
    v = v * np.array([radius, radius, height])
    if axis == "y":
        v = v[:, [0, 2, 1]] * np.array([1.0, -1.0, 1.0])  # z -> y, keeping the faces' orientation
    return v + np.asarray(centre, dtype=np.float64), f


def _ico(radius, centre, subdivisions=1, rng=None, bump=0.0):
    v, f = _template("sphere", subdivisions)
    v = v * radius
    if bump:
        v = v * (1 + bump * rng.uniform(-1, 1, (len(v), 1)))
    return v + np.asarray(centre, dtype=np.float64), f
