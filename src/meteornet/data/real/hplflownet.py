"""HPLFlowNet-style scene-flow folders (``<root>/<sample>/pc1.npy, pc2.npy``): corresponding
points, a depth cut that knows the axes of the points."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

import os
from pathlib import Path

import numpy as np

from ..params import known_params, need_root
from .scene_flow_files import _check_points, _FlowFiles


#: the axes a scene-flow folder's points may be in: (forward, up) as (column, sign)
AXES = {"camera": ((2, 1.0), (1, -1.0)),  # x right, y down, z forward (HPLFlowNet's KITTI / FlyingThings3D files)
        "ego": ((0, 1.0), (2, 1.0))}     # x forward, y left, z up (a LiDAR's or vehicle's frame: AV2, nuScenes, KITTI velodyne)


def up_axis_problem(points: np.ndarray, axes: str) -> str | None:
    """Why ``points`` (a street scene, mostly ground) are not in ``axes`` (None when they may
    be): the axis along which they spread least is the vertical one, and it must be the
    up axis of ``axes``."""
    if len(points) < 50:
        return None
    spread = np.percentile(points, 95, axis=0) - np.percentile(points, 5, axis=0)
    vertical = int(np.argmin(spread))
    up = AXES[axes][1][0]
    if vertical == up:
        return None
    fits = [k for k, (_, (col, _)) in AXES.items() if col == vertical]
    return (f"its points spread least along {'xyz'[vertical]} (the vertical of a street scene), but {axes} axes have "
            f"{'xyz'[up]} vertical" + (f": set data.params.axes={fits[0]}" if fits else ""))


class HPLFlowNetFolders(_FlowFiles):
    """HPLFlowNet-style folders ``root/<sample>/pc1.npy, pc2.npy`` (FlyingThings3D_subset or
    KITTI): ``flow = pc2 - pc1`` (corresponding points), points beyond ``depth_cut`` in either
    frame dropped; ``remove_ground`` drops ``y < -1.4`` (only for raw KITTI folders that
    still hold the ground).

    ``axes``: ``camera`` (x right, y down, z forward: HPLFlowNet's files; the cut is the
    original's ``z < depth_cut``, which assumes a forward-looking view: points behind the
    camera, z < 0, would all survive it) or ``ego`` (x forward, y left, z up: a 360-degree
    LiDAR's frame; the cut is on the horizontal range ``sqrt(x^2 + y^2) < depth_cut``, in every
    direction). ``meteornet data check hplflownet`` names a file whose vertical axis is not the
    one ``axes`` assumes, and points behind the camera in camera axes."""

    protocol = "HPLFlowNet-style (corresponding points, depth < 35 m, no occlusion)"

    def __init__(self, root: str | os.PathLike, num_points: int = 8192, seed: int = 0, depth_cut: float = 35.0,
                 remove_ground: bool = False, axes: str = "camera"):
        if axes not in AXES:
            raise ValueError(f"axes must be one of {', '.join(AXES)}, got {axes!r}")
        if remove_ground and axes != "camera":
            raise ValueError("remove_ground drops y < -1.4 of KITTI's camera axes; with axes=ego remove the ground first")
        folders = sorted(d for d in Path(root).iterdir() if d.is_dir() and (d / "pc1.npy").exists())
        self.depth_cut, self.remove_ground, self.axes = depth_cut, remove_ground, axes
        if axes == "ego":
            self.protocol = f"HPLFlowNet-style (corresponding points, horizontal range < {depth_cut:g} m, no occlusion)"
        super().__init__(folders, num_points, seed, 2)

    def load(self, i) -> tuple[np.ndarray, np.ndarray]:
        """pc1, pc2 of sample ``i`` as stored (checked, before any cut)."""
        d = self.files[i]
        try:
            p1, p2 = np.load(d / "pc1.npy", allow_pickle=False), np.load(d / "pc2.npy", allow_pickle=False)
        except FileNotFoundError as e:
            raise ValueError(f"{d}: {e.filename} is missing") from None
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"{d}: unreadable pc1.npy / pc2.npy ({type(e).__name__}: {e})") from None
        p1, p2 = _check_points(d, "pc1.npy", p1), _check_points(d, "pc2.npy", p2)
        if p1.shape != p2.shape:
            raise ValueError(f"{d}: pc1 {p1.shape} and pc2 {p2.shape} must correspond point by point")
        return p1, p2

    def near(self, p: np.ndarray) -> np.ndarray:
        if self.axes == "camera":
            return p[:, 2] < self.depth_cut
        return np.hypot(p[:, 0], p[:, 1]) < self.depth_cut

    def read(self, i):
        d = self.files[i]
        p1, p2 = self.load(i)
        keep = self.near(p1) & self.near(p2)
        if self.remove_ground:
            keep &= (p1[:, 1] > -1.4) & (p2[:, 1] > -1.4)
        if not keep.any():
            raise ValueError(f"{d}: no point is left after the depth cut {self.depth_cut}")
        p1, p2 = p1[keep], p2[keep]
        return [p1, p2], p2 - p1, np.ones(len(p1), bool)


def build_hplflownet(cfg: "DataConfig", split: str, num_frames: int):
    """The ``hplflownet`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    if num_frames != 2:
        raise ValueError("HPLFlowNet-style folders hold 2 frames: num_frames must be 2")
    root = Path(need_root(cfg))
    sub = {"train": "train", "val": "val", "test": "val"}[split] if (root / "train").is_dir() else None
    return HPLFlowNetFolders(root / sub if sub else root, seed=cfg.data_seed,
                             **known_params(cfg, {"num_points", "depth_cut", "remove_ground", "axes"}))
