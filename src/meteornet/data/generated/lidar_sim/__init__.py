"""A ray-cast LiDAR: spinning multi-beam sensors of real units (:mod:`.sensors`) cast into
triangle meshes with Embree (:mod:`.raycast`): scan rings, occlusion, range noise, missing
returns and intensity, with the exact surface point of every return; street scenes of moving
meshes (:mod:`.scene`, :mod:`.street`) swept with labels and exact scene flow per point
(:mod:`.sequence`). Needs the ``lidar`` extra (trimesh; embreex for speed)."""

from .raycast import Scan, cast, engine
from .scene import CLASSES, Actor, Scene
from .sensors import SENSORS, Sensor, sensor
from .sequence import sweep
from .street import StreetConfig, street

__all__ = ["CLASSES", "SENSORS", "Actor", "Scan", "Scene", "Sensor", "StreetConfig", "cast", "engine", "sensor", "street",
           "sweep"]
