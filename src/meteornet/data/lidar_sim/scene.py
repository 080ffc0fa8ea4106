"""Street scenes as triangle meshes with rigid motion: what the ray-cast LiDAR looks at.

A scene is a list of :class:`Actor` s, each a mesh in its own body frame with a class, an
instance id, an albedo and a planar motion (speed along its heading, yaw rate: constant, so
a straight line or a circular arc), plus an ego vehicle that carries the sensor with the same
kind of motion. :meth:`Scene.mesh_at` places every actor at time ``t``; the face-to-actor map
gives each return its class and instance, :meth:`Scene.pose_at` the motion of the surface
point it hit (so exact scene flow for every point, occluded or not).

:func:`street` draws a street from a seed: a two-lane road along x with lane markings, raised
sidewalks, fences, buildings with facade relief (recessed windows, balconies), poles, traffic
signs and lights, trees, parked and moving cars, cyclists, standing and walking pedestrians,
in the class set of SYNTHIA (:data:`CLASSES`), sizes and speeds of real ones.
"""

from __future__ import annotations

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
        self._offsets = np.cumsum([0] + [len(a.faces) for a in self.actors])

    def sensor_pose(self, t) -> np.ndarray:
        """(..., 4, 4) sensor-to-world at ``t`` (the sensor ``sensor_height`` above the ego's origin)."""
        p = planar_pose(*self.ego_start, self.ego_speed, self.ego_yaw_rate, t)
        p[..., :3, 3] += p[..., :3, 2] * self.sensor_height
        return p

    def mesh_at(self, t: float):
        """``(trimesh.Trimesh, face_actor, albedo)`` of the whole scene at time ``t``."""
        import trimesh

        verts, faces, base = [], [], 0
        for a in self.actors:
            P = a.pose(t) if a.moving else a.pose(0.0)
            verts.append(a.vertices @ P[:3, :3].T + P[:3, 3])
            faces.append(a.faces + base)
            base += len(a.vertices)
        mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
        return mesh, self.face_actor(), np.concatenate([a.albedo for a in self.actors])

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


def _part(mesh, label: str, albedo: float):
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), C[label], albedo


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


def _box(size, centre):
    import trimesh

    return trimesh.creation.box(size, trimesh.transformations.translation_matrix(centre))


def _cyl(radius, height, centre, sections=10):
    import trimesh

    return trimesh.creation.cylinder(radius, height, sections=sections,
                                     transform=trimesh.transformations.translation_matrix(centre))
