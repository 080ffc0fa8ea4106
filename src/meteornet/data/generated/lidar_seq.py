"""Generated LiDAR sequences: street scenes swept by a simulated spinning LiDAR
(:mod:`meteornet.data.generated.lidar_sim`), for segmentation (``lidar_seg``) and scene flow
(``lidar_flow``).

Item ``i`` of a split is one street drawn from a seed derived from ``(seed, split, i)`` and
``num_frames`` consecutive sweeps of it (frame ``T-1`` the newest). Each frame keeps the
returns within ``max_range`` metres (horizontal) of the sensor and draws ``num_points`` of them
at random (with replacement only if fewer returned). Features: the intensity ``(T, N, 1)``.
With ``pool`` (> ``num_points``) an item keeps ``pool`` returns per frame and the dataset reads
``num_points`` of them (:class:`meteornet.data.pipeline.wrappers.PointSubsets`): the same subset in
evaluation, a fresh one every epoch in training, as the real datasets' loaders draw a fresh
subset of a whole sweep (``data.resample: epoch``, FlowNet3D's and MeteorNet's loaders).

``lidar_seg`` (SYNTHIA's 12 classes, :data:`CLASSES`): ``points (T, N, 3)``, ``features``,
``labels (T, N)``, ``instance (T, N)``, ``backward_flow (T, N, 3)``. With ``ego_motion:
remove`` (the default, as the KITTI segmentation loader does with its poses) every frame is
moved into the newest frame's sensor coordinates by the sensor pose at each frame's start, so
static things stand still across frames; the skew of the rolling shutter within a frame stays,
as it does with real per-frame poses. ``keep``: each point in the sensor frame at its own
firing time. ``backward_flow``: where each point's surface point was one revolution earlier,
in the coordinates of the previous frame's cloud, minus the point (noise-free; what
chained-flow grouping follows).

``lidar_flow``: ``points (T, N, 3)`` each frame in its own sensor coordinates (ego motion
kept: the scene-flow presets' and KITTI's convention), ``features``, ``flow (N, 3)`` of the
reference frame ``T-2``'s points to where their surface points are one revolution later, in
the sensor coordinates then; ``mask (N,)`` False where that position leaves ``max_range``;
``ego_flow (N, 3)`` the flow the ego motion alone would give (a static world);
``moving (N,)`` True on points of moving objects; ``backward_flow (T, N, 3)`` as in
``lidar_seg``, each frame's into the previous frame's own coordinates (chained-flow grouping).

``ground: remove`` keeps only the returns measured at least :data:`GROUND_CUT` above the road
(before drawing the ``num_points``): the KITTI scene-flow protocol (FlowNet3D, HPLFlowNet) and
the Argoverse 2 challenge evaluate the points off the ground, whose flow a local match can see.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from .base import GeneratedSequences
from .lidar_sim.scene import CLASSES
from ..params import dataclass_params, split_size
from ..pipeline.wrappers import LastFrames

if TYPE_CHECKING:
    from ..section import DataConfig

#: ``ground: remove`` keeps the returns at least this high (m) above the road, measured in the
#: sensor frame: the KITTI scene-flow protocol drops y < -1.4 m under its 1.65 m camera (0.25 m);
#: 0.3 m also clears the 0.15 m sidewalks under the range noise
GROUND_CUT = 0.3

__all__ = ["CLASSES", "LidarSceneConfig", "LidarSequences", "build_lidar_flow", "build_lidar_seg", "check_config",
           "make_lidar_sequence"]


@dataclass(frozen=True)
class LidarSceneConfig:
    num_frames: int = 3
    num_points: int = 8192
    sensor: str = "hdl64"
    max_range: float = 35.0
    slices: int = 16
    ego_motion: str = "remove"  # lidar_seg: remove | keep (lidar_flow always keeps it)
    ego_speed: tuple[float, float] = (5.0, 15.0)
    noise: bool = True
    ground: str = "keep"  # keep | remove: drop returns below GROUND_CUT above the road (the scene-flow protocols)
    pool: int = 0  # returns kept per frame in an item, num_points of them read (0: num_points, read all)


def check_config(cfg: LidarSceneConfig, task: str) -> None:
    """Refuse options no item can be made with, naming the option."""
    for key, allowed in (("ego_motion", ("remove", "keep")), ("ground", ("remove", "keep"))):
        if getattr(cfg, key) not in allowed:
            raise ValueError(f"data.params.{key} must be 'remove' or 'keep', got {getattr(cfg, key)!r}")
    if task not in ("seg", "flow"):
        raise ValueError(f"task must be 'seg' or 'flow', got {task!r}")
    least = 2 if task == "flow" else 1
    if cfg.num_frames < least or cfg.num_points < 1 or cfg.max_range <= 0:
        raise ValueError(f"lidar_{task} needs num_frames >= {least}, num_points >= 1 and max_range > 0, got "
                         f"{cfg.num_frames}, {cfg.num_points}, {cfg.max_range}")
    if cfg.pool and cfg.pool < cfg.num_points:
        raise ValueError(f"data.params.pool ({cfg.pool}) must be 0 or at least num_points ({cfg.num_points})")


def make_lidar_sequence(seed: int, cfg: LidarSceneConfig = LidarSceneConfig(), task: str = "seg") -> dict[str, torch.Tensor]:
    """One item of ``lidar_seg`` (``task="seg"``) or ``lidar_flow`` (``"flow"``) from ``seed``."""
    from .lidar_sim import StreetConfig, sensor, street, sweep
    from .lidar_sim.scene import to_frame, transform

    check_config(cfg, task)
    rng = np.random.default_rng(seed)
    scene = street(rng, StreetConfig(ego_speed=tuple(cfg.ego_speed)))
    sen = sensor(cfg.sensor)
    period = 1.0 / sen.rate_hz
    T, N = cfg.num_frames, cfg.pool or cfg.num_points
    frame_pose = scene.sensor_pose(np.arange(T) * period)  # (T, 4, 4) at each frame's start
    common = np.linalg.inv(frame_pose[T - 1])
    out = {k: [] for k in ("points", "features", "labels", "instance", "backward_flow")}
    for f in range(T):
        sw = sweep(scene, sen, f, slices=cfg.slices, rng=rng, noise=cfg.noise)
        keep = np.hypot(sw["points"][:, 0], sw["points"][:, 1]) <= cfg.max_range
        if cfg.ground == "remove":  # measured height, as a height threshold on real sweeps
            keep &= sw["points"][:, 2] >= GROUND_CUT - scene.sensor_height
        near = np.nonzero(keep)[0]
        if len(near) == 0:
            raise ValueError(f"sweep {f} of scene seed {seed} has no return within max_range={cfg.max_range} m"
                             + (" above the ground" if cfg.ground == "remove" else ""))
        pick = rng.choice(near, N, replace=len(near) < N)
        t, world = sw["time"][pick], sw["world"][pick]
        obs = sw["points"][pick].astype(np.float64)
        clean = to_frame(scene.sensor_pose(t), world)  # the point without noise, in the sensor at its time
        prev = clean + sw["backward_flow"][pick]  # its surface point a revolution earlier, in the sensor then
        if task == "seg" and cfg.ego_motion == "remove":
            to_c = common @ frame_pose[f]  # this frame's sensor (at its start) -> the newest frame's
            prev_c = common @ (frame_pose[f - 1] if f else scene.sensor_pose(-period))
            obs, clean, prev = transform(to_c, obs), transform(to_c, clean), transform(prev_c, prev)
        out["points"].append(obs)
        out["features"].append(sw["intensity"][pick, None])
        out["labels"].append(sw["label"][pick])
        out["instance"].append(sw["instance"][pick])
        out["backward_flow"].append(prev - clean)
        if task == "flow" and f == T - 2:
            target = clean + sw["flow"][pick]
            flow = {"flow": sw["flow"][pick], "ego_flow": to_frame(scene.sensor_pose(t + period), world) - clean,
                    "mask": np.hypot(target[:, 0], target[:, 1]) <= cfg.max_range,
                    "moving": np.linalg.norm(sw["flow_static_ego"][pick], axis=1) > 1e-6}
    item = {"points": torch.from_numpy(np.stack(out["points"]).astype(np.float32)),
            "features": torch.from_numpy(np.stack(out["features"]).astype(np.float32))}
    if task == "seg":
        item.update(labels=torch.from_numpy(np.stack(out["labels"]).astype(np.int64)),
                    instance=torch.from_numpy(np.stack(out["instance"]).astype(np.int64)),
                    backward_flow=torch.from_numpy(np.stack(out["backward_flow"]).astype(np.float32)))
    else:
        item.update(backward_flow=torch.from_numpy(np.stack(out["backward_flow"]).astype(np.float32)),
                    flow=torch.from_numpy(flow["flow"].astype(np.float32)), mask=torch.from_numpy(flow["mask"]),
                    ego_flow=torch.from_numpy(flow["ego_flow"].astype(np.float32)), moving=torch.from_numpy(flow["moving"]))
    return item


class LidarSequences(GeneratedSequences):
    """``split`` in {"train", "val", "test"}; item ``i``: :func:`make_lidar_sequence` of a
    seed derived from ``(seed, split, i)``; ``task`` "seg" or "flow"."""

    classes = CLASSES

    def __init__(self, split: str, num_sequences: int, seed: int = 0, config: LidarSceneConfig = LidarSceneConfig(),
                 task: str = "seg"):
        self.task = task
        super().__init__(split, num_sequences, seed, config)

    def check(self, num_sequences: int, config: LidarSceneConfig) -> None:
        super().check(num_sequences, config)
        from .lidar_sim import sensor

        sensor(config.sensor)  # refuses unknown names, listing the known
        check_config(config, self.task)

    @property
    def draw_points(self) -> int | None:
        """Points per frame to read of each item's ``pool`` (None: read them all)."""
        return self.config.num_points if self.config.pool > self.config.num_points else None

    def make(self, index: int) -> dict[str, torch.Tensor]:
        return make_lidar_sequence(self.item_seed(index), self.config, self.task)

    def generator_files(self) -> list[Path]:
        from . import lidar_sim

        return [*super().generator_files(), *sorted(Path(lidar_sim.__file__).parent.glob("*.py"))]

    def describe(self) -> dict:
        out = {**super().describe(), "task": self.task}
        if self.config.pool:  # the item holds the pool whatever the points read of it: one cache for all
            del out["num_points"]
        return out


def _build(cfg: "DataConfig", split: str, num_frames: int, task: str):
    params = {"num_frames": num_frames, **cfg.params}
    ds = LidarSequences(split, split_size(cfg, split), cfg.data_seed, dataclass_params(LidarSceneConfig, params, cfg.name),
                        task)
    return LastFrames(ds, num_frames)


def build_lidar_seg(cfg: "DataConfig", split: str, num_frames: int):
    """The ``lidar_seg`` dataset of a ``data`` config section."""
    return _build(cfg, split, num_frames, "seg")


def build_lidar_flow(cfg: "DataConfig", split: str, num_frames: int):
    """The ``lidar_flow`` dataset of a ``data`` config section."""
    return _build(cfg, split, num_frames, "flow")
