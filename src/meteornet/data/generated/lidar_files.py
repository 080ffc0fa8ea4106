"""``meteornet data generate lidar``: a simulated drive written as files in the formats of real
LiDAR datasets, every file written atomically.

``OUT/`` holds, for frames ``000000 .. K-1`` (one revolution each, 10 Hz):

* ``velodyne/<f>.bin``: float32 ``x, y, z, intensity`` per return, in the sensor frame at the
  return's firing time (KITTI's raw Velodyne layout, read by :func:`meteornet.data.real.kitti.read_velodyne`
  and ``meteornet predict``);
* ``labels/<f>.label``: uint32 per return, SemanticKITTI's layout: the class id
  (:data:`meteornet.data.generated.lidar_seq.CLASSES`, SYNTHIA's 12) in the low 16 bits, the instance in
  the high 16 (0 for stuff: road, buildings, ...; 1 + the object's id for cars, pedestrians,
  cyclists, poles, signs);
* ``flow/<f>.npz``: per return ``flow`` (to the surface point's position one revolution later,
  in the sensor frame then), ``flow_static_ego`` (both ends in this frame: the object's own
  motion), ``backward_flow`` (one revolution earlier, in the sensor frame then), float32 (N, 3);
* ``kitti_meteornet/<f0>.npz`` for every window ``f0 .. f0+3``: MeteorNet's multi-frame KITTI
  sample (``points1 .. points4`` = frames f0 .. f0+3, ``flow`` of f0, ``mask``), read by the
  ``kitti_meteornet`` dataset (``data.root: OUT/kitti_meteornet``);
* ``poses.txt`` (KITTI odometry: 12 numbers per line, the 3 x 4 sensor-to-world matrix at each
  frame's start), ``times.txt`` (seconds), ``meta.json`` (sensor, seed, classes, conventions).

Coordinates: the sensor's (x forward, y left, z up), not KITTI's rectified camera frame.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ...utils.atomic import atomic_savez, atomic_write, atomic_write_text

#: classes with instances in the .label files (the others are stuff, instance 0)
THINGS = ("pole", "car", "traffic_sign", "pedestrian", "bicycle", "traffic_light")


def generate_lidar(out: str | os.PathLike, sensor: str = "hdl64", frames: int = 10, seed: int = 0, slices: int = 16,
                   ego_speed: tuple[float, float] = (5.0, 15.0)) -> dict:
    """Write ``frames`` sweeps of one street drawn from ``seed`` into ``out`` (which must be
    missing or empty: nothing is overwritten). Returns a summary (frames, points, files)."""
    from .lidar_sim import CLASSES, StreetConfig, street, sweep
    from .lidar_sim import sensor as get_sensor

    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    sen = get_sensor(sensor)
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out} exists and is not an empty folder: choose a new --out (nothing is overwritten)")
    rng = np.random.default_rng(seed)
    scene = street(rng, StreetConfig(ego_speed=tuple(ego_speed)))
    period = 1.0 / sen.rate_hz
    things = np.array([c in THINGS for c in CLASSES])
    window, counts, written = [], [], 0  # the last 4 frames' points and flow, for the multi-frame samples
    for f in range(frames):
        sw = sweep(scene, sen, f, slices=slices, rng=rng)
        scan = np.concatenate([sw["points"], sw["intensity"][:, None]], axis=1).astype(np.float32)
        atomic_write(out / "velodyne" / f"{f:06d}.bin", lambda fh, a=scan: fh.write(a.tobytes()))
        inst = np.where(things[sw["label"]], sw["instance"] + 1, 0).astype(np.uint32)
        label = (sw["label"].astype(np.uint32) & 0xFFFF) | (inst << 16)
        atomic_write(out / "labels" / f"{f:06d}.label", lambda fh, a=label: fh.write(a.tobytes()))
        atomic_savez(out / "flow" / f"{f:06d}.npz", flow=sw["flow"], flow_static_ego=sw["flow_static_ego"],
                     backward_flow=sw["backward_flow"])
        written += 3
        counts.append(len(scan))
        window = [*window[-3:], (sw["points"].astype(np.float64), sw["flow"])]
        if len(window) == 4:
            f0 = f - 3
            pts = {f"points{k + 1}": window[k][0] for k in range(4)}
            flow = window[0][1].astype(np.float64)
            atomic_savez(out / "kitti_meteornet" / f"{f0:06d}.npz", **pts, flow=flow, mask=np.ones(len(flow), bool))
            written += 1
    poses = scene.sensor_pose(np.arange(frames) * period)
    atomic_write_text(out / "poses.txt", "".join(" ".join(f"{v:.9e}" for v in p[:3].reshape(-1)) + "\n" for p in poses))
    atomic_write_text(out / "times.txt", "".join(f"{f * period:.6f}\n" for f in range(frames)))
    meta = {"sensor": sen.name, "rings": sen.rings, "columns": sen.columns, "rate_hz": sen.rate_hz, "seed": seed,
            "frames": frames, "slices": slices, "classes": list(CLASSES), "things": list(THINGS),
            "axes": "sensor: x forward, y left, z up (metres)", "ego_speed": scene.ego_speed}
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=1) + "\n")
    return {"frames": frames, "points": counts, "files": written + 3, "out": str(out)}
