"""Datasets: the paper's real datasets, generated ones, the readers of point files, and what
stands between a dataset and a batch. One entry point, :mod:`meteornet.data.registry`
(``build_dataset(data_config, split, num_frames)``, the table of every dataset by name).

The rooms, lowest first (a room imports only from rooms below it; ``tests/test_layering.py``):

* :mod:`~meteornet.data.formats`: point files a user brings (``.npy``, ``.ply``, ``.pcd``, ``.las``,
  text) and the layouts of raw ``.bin`` files (KITTI, nuScenes / Lyft, xyz);
* :mod:`~meteornet.data.pipeline`: point subsets, augmentation, the dataset wrappers (last frames,
  clips, memory and disk caches, ICP backward flows), statistics of what a network samples;
* :mod:`~meteornet.data.section`, :mod:`~meteornet.data.params`: the ``data`` section of a run's
  configuration, as the builders read it;
* :mod:`~meteornet.data.real`: the paper's real datasets (MSRAction3D, Synthia 4D, KITTI segmentation
  and scene flow, FlyingThings3D, the released scene-flow formats, HPLFlowNet folders) and
  Argoverse 2 scene flow, each with its loader, ``prepare_*`` and ``check_*`` side by side;
* :mod:`~meteornet.data.generated`: datasets generated from a seed (no download): the paper's toy
  particles, actions, street segmentation, scene flow, and the ray-cast LiDAR
  (:mod:`~meteornet.data.generated.lidar_sim`) with its ``lidar_seg`` / ``lidar_flow`` datasets;
* :mod:`~meteornet.data.registry`: every dataset by name.

The names below are read on first use (``import meteornet.data`` imports no dataset).
"""

from __future__ import annotations

import importlib

#: name -> the module that holds it
_EXPORTS = {
    "ACTIONS": "generated.synthetic_action", "ActionConfig": "generated.synthetic_action",
    "SyntheticAction": "generated.synthetic_action", "make_action_sequence": "generated.synthetic_action",
    "FlowSceneConfig": "generated.synthetic_flow", "SyntheticFlow": "generated.synthetic_flow",
    "make_flow_sequence": "generated.synthetic_flow",
    "ToyParticles": "generated.toy", "make_toy_particles": "generated.toy", "toy_splits": "generated.toy",
    "build_dataset": "registry", "list_datasets": "registry", "register_dataset": "registry",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
