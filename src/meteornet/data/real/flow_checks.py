"""The checks of the scene-flow files (``meteornet data check``): every file of a folder read
as its loader reads it, problems named with the file."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .hplflownet import HPLFlowNetFolders, up_axis_problem
from .jobs import check_flow_dataset
from .scene_flow_files import FlyingThings3DFlowNet3D, KITTIFlowNet3D, MultiFrameFiles


def check_flow_file(f: Path, num_frames: int = 4) -> list[str]:
    """Problems of one multi-frame scene-flow file (MeteorNet's ``.npz`` layout)."""
    ds = MultiFrameFiles([f], 1, 0, num_frames)
    try:
        frames, flow, mask, backward = ds.read(0)
    except ValueError as e:
        return [str(e) if str(e).startswith(str(f)) else f"{f}: {e}"]
    problems = []
    if not mask.any():
        problems.append(f"{f}: mask is all False (no valid reference point)")
    if np.abs(flow).max() > 1e3:
        problems.append(f"{f}: flow reaches {np.abs(flow).max():.3g} (broken disparity?)")
    return problems


def check_flyingthings3d_flownet3d(root: str | os.PathLike) -> list[str]:
    """Problems of FlowNet3D's FlyingThings3D folder (``TRAIN*.npz``, ``TEST*.npz``)."""

    problems = []
    for split in ("train", "test"):
        try:
            problems += check_flow_dataset(FlyingThings3DFlowNet3D(root, split))
        except ValueError as e:
            problems.append(f"{root}: the {split} split: {e}")
    return problems


def check_kitti_flownet3d(root: str | os.PathLike) -> list[str]:
    """Problems of FlowNet3D's KITTI folder (``*.npz`` with ``pos1, pos2, gt``)."""

    try:
        return check_flow_dataset(KITTIFlowNet3D(root))
    except ValueError as e:
        return [f"{root}: {e}"]


def check_hplflownet(root: str | os.PathLike, axes: str = "camera") -> list[str]:
    """Problems of HPLFlowNet-style folders (``<root>/{train,val}/<sample>/pc1.npy, pc2.npy``),
    their points taken to be in ``axes`` (see :class:`HPLFlowNetFolders`)."""

    root = Path(root)
    subs = [root / s for s in ("train", "val") if (root / s).is_dir()] or [root]
    problems = []
    for sub in subs:
        try:
            ds = HPLFlowNetFolders(sub, axes=axes)
            problems += check_flow_dataset(ds)
        except ValueError as e:
            problems.append(f"{sub}: {e}")
            continue
        for i, d in enumerate(ds.files):
            try:
                p1, _ = ds.load(i)
            except ValueError:
                continue  # named above
            why = up_axis_problem(p1, axes)
            if why:
                problems.append(f"{d}: {why}")
            elif axes == "camera" and (p1[:, 2] < 0).any():
                problems.append(f"{d}: {int((p1[:, 2] < 0).sum())} points lie behind the camera (z down to "
                                f"{p1[:, 2].min():.0f} m): a 360-degree cloud? the cut z < {ds.depth_cut:g} keeps them all; "
                                "give it in ego axes (z up) with data.params.axes=ego")
    return problems
