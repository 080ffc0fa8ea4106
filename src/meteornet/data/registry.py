"""Datasets by name, for the engine: ``build_dataset(data_config, split, num_frames)``.

One table, :data:`DATASETS`, says for every dataset name the task it serves, the module that
owns it (its format, loader, ``prepare_*`` and ``check_*``) and the builder there that makes
a split from a ``data`` config section; the module is imported only when the dataset is used.
``register_dataset`` adds a dataset of one's own.

Every dataset yields dicts of tensors with named keys: ``points (T, N, 3)``, optional
``features (T, N, C)``, the task's targets (``label`` / ``labels (T, N)`` / ``flow (N, 3)``
and ``mask (N,)``), optional ``backward_flow (T, N, 3)``, and ``sequence_id``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

    from .section import DataConfig

__all__ = ["CHECK_NAMES", "DATASETS", "DATASET_SPLITS", "DATASET_TASKS", "PREPARE_NAMES", "Clips", "DatasetSpec", "DiskCache",
           "EpochItems", "LastFrames", "MemoryCache", "PointSubsets", "RigidBackwardFlows", "build_dataset", "checker",
           "class_names", "data_config", "dataset_splits", "list_datasets", "preparer", "register_dataset"]

#: the dataset wrappers (:mod:`meteornet.data.pipeline.wrappers`), importable from here too; read
#: on first use, so that the table below is read without importing torch (``meteornet --help``)
_WRAPPERS = ("Clips", "DiskCache", "EpochItems", "LastFrames", "MemoryCache", "PointSubsets", "RigidBackwardFlows")


def __getattr__(name: str):
    if name in _WRAPPERS:
        from .pipeline import wrappers

        return getattr(wrappers, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class DatasetSpec:
    """A dataset's entry: ``task`` it serves; ``module`` that owns it and ``builder``, the
    function there (or a callable) ``builder(data: DataConfig, split, num_frames) -> Dataset``;
    ``splits`` it has; ``prepare`` / ``check``: names of its functions in ``module`` for
    ``meteornet data prepare | check`` (None: none); ``classes``: the module attribute of its
    class names in label order."""

    task: str
    module: str
    builder: str | Callable
    splits: tuple[str, ...] = ("train", "val", "test")
    prepare: str | None = None
    check: str | None = None
    classes: str | None = None

    def function(self, attr: str | Callable) -> Callable:
        """``attr`` itself if callable, else the function of that name in ``module`` (or in
        another module: ``".module:function"``)."""
        if callable(attr):
            return attr
        module, _, fn = attr.rpartition(":") if ":" in attr else (self.module, ":", attr)
        return getattr(importlib.import_module(module, __package__), fn)


_FLOW_FILES = ".real.scene_flow_files"
DATASETS: dict[str, DatasetSpec] = {
    "synthetic_flow": DatasetSpec("flow", ".generated.synthetic_flow", "build_synthetic_flow"),
    "synthetic_seg": DatasetSpec("seg", ".generated.synthetic_seg", "build_synthetic_seg", classes="CLASSES"),
    "synthetic_action": DatasetSpec("cls", ".generated.synthetic_action", "build_synthetic_action", classes="ACTIONS"),
    "lidar_seg": DatasetSpec("seg", ".generated.lidar_seq", "build_lidar_seg", classes="CLASSES"),
    "lidar_flow": DatasetSpec("flow", ".generated.lidar_seq", "build_lidar_flow"),
    "msr_action": DatasetSpec("cls", ".real.msr_action", "build_msr_action", ("train", "test"), "prepare_msr_action", "check_msr_action"),
    "ntu": DatasetSpec("cls", ".real.ntu", "build_ntu", ("train", "test"), "prepare_ntu", "check_ntu"),
    "synthia": DatasetSpec("seg", ".real.synthia", "build_synthia", prepare=".real.synthia_prepare:prepare_synthia",
                           check=".real.synthia_prepare:check_synthia", classes="CLASSES"),
    "kitti_seg": DatasetSpec("seg", ".real.kitti", "build_kitti_seg", ("train", "val"), ".real.kitti_prepare:prepare_kitti_seg",
                             ".real.kitti_prepare:check_kitti_seg", "CLASSES"),
    "flyingthings3d_meteornet": DatasetSpec("flow", _FLOW_FILES, "build_flyingthings3d_meteornet", ("train", "test")),
    "kitti_meteornet": DatasetSpec("flow", _FLOW_FILES, "build_kitti_meteornet", ("train", "test"),
                                   check=".real.kitti_flow:check_kitti_meteornet"),
    "flyingthings3d_flownet3d": DatasetSpec("flow", _FLOW_FILES, "build_flyingthings3d_flownet3d", ("train", "test"),
                                            check=".real.flow_checks:check_flyingthings3d_flownet3d"),
    "kitti_flownet3d": DatasetSpec("flow", _FLOW_FILES, "build_kitti_flownet3d", ("test",),
                                   check=".real.flow_checks:check_kitti_flownet3d"),
    "hplflownet": DatasetSpec("flow", ".real.hplflownet", "build_hplflownet", ("train", "test"), check=".real.flow_checks:check_hplflownet"),
}
#: raw datasets ``meteornet data prepare`` makes that are read under another name
#: (FlyingThings3D -> flyingthings3d_meteornet, KITTI scene flow -> kitti_meteornet)
PREPARE_ONLY: dict[str, tuple[str, str, str | None]] = {
    "flyingthings3d": (".real.flyingthings3d", "prepare_flyingthings3d", "check_flyingthings3d"),
    "kitti_flow": (".real.kitti_flow", "prepare_kitti_flow", None),
}
#: kept for callers of the earlier names: the task each dataset serves, and the splits of
#: those that do not have all three (no validation split: best.pt = last.pt)
DATASET_TASKS: dict[str, str] = {k: s.task for k, s in DATASETS.items()}
DATASET_SPLITS: dict[str, tuple[str, ...]] = {k: s.splits for k, s in DATASETS.items() if s.splits != ("train", "val", "test")}
#: ``meteornet data prepare NAME`` / ``check NAME``: the names, read without importing a dataset
PREPARE_NAMES: tuple[str, ...] = tuple(sorted([k for k, s in DATASETS.items() if s.prepare] + list(PREPARE_ONLY)))
CHECK_NAMES: tuple[str, ...] = tuple(sorted([k for k, s in DATASETS.items() if s.check] +
                                            [k for k, (_, _, check) in PREPARE_ONLY.items() if check]))


def preparer(name: str) -> Callable:
    """``prepare_*(raw, out, workers=..., ...)`` of ``meteornet data prepare NAME`` (its module imported now)."""
    if name in PREPARE_ONLY:
        module, prepare, _ = PREPARE_ONLY[name]
        return DatasetSpec("", module, "").function(prepare)
    if name not in PREPARE_NAMES:
        raise ValueError(f"no prepare for dataset {name!r}; available: {', '.join(PREPARE_NAMES)}")
    return DATASETS[name].function(DATASETS[name].prepare)


def checker(name: str) -> Callable:
    """``check_*(folder, ...) -> list of problems`` of ``meteornet data check NAME`` (its module imported now)."""
    if name not in CHECK_NAMES:
        raise ValueError(f"no check for dataset {name!r}; available: {', '.join(CHECK_NAMES)}")
    if name in PREPARE_ONLY:
        module, _, check = PREPARE_ONLY[name]
        return DatasetSpec("", module, "").function(check)
    return DATASETS[name].function(DATASETS[name].check)


def class_names(name: str) -> tuple[str, ...] | None:
    """The class names of a classification / segmentation dataset, in label order (None when
    the dataset has none, e.g. scene flow, or labels without names)."""
    spec = DATASETS.get(name)
    if spec is None or spec.classes is None:
        return None
    return tuple(getattr(importlib.import_module(spec.module, __package__), spec.classes))


def data_config(cfg: DataConfig | dict) -> DataConfig:
    """A ``data`` config section as a :class:`meteornet.config.DataConfig` (a dict: over the
    defaults, its keys checked)."""
    from .section import DataConfig

    return cfg if isinstance(cfg, DataConfig) else DataConfig.from_dict(cfg)


def dataset_splits(cfg: DataConfig | dict) -> tuple[str, ...]:
    """The splits a real dataset's ``data`` section has (no "val": ``best.pt`` = ``last.pt``).
    MSRAction3D and NTU RGB+D have one where ``data.params.val_subjects`` holds out training subjects.
    Synthia trains on train + 05-FOG by default (the original's ``trainval_raw.txt``), so its
    validation split exists only with ``data.params.train_split: train``."""
    cfg = data_config(cfg)
    if cfg.name in ("msr_action", "ntu"):  # a validation split of held-out training subjects, when asked
        return ("train", "val", "test") if cfg.params.get("val_subjects") else ("train", "test")
    if cfg.name == "synthia":
        held_out = cfg.params.get("train_split", "trainval") == "train"
        return ("train", "val", "test") if held_out else ("train", "test")
    return DATASET_SPLITS.get(cfg.name, ("train", "val", "test"))


def register_dataset(name: str, task: str, splits: tuple[str, ...] = ("train", "val", "test")):
    """Decorator: ``@register_dataset("mine", "seg")`` on ``builder(data: DataConfig, split, num_frames)``
    (the ``data`` section, typed: ``data.params``, ``data.root``, ``data.data_seed``, ...)."""

    def deco(fn):
        DATASETS[name] = DatasetSpec(task, fn.__module__, fn, splits)
        DATASET_TASKS[name] = task
        if splits != ("train", "val", "test"):
            DATASET_SPLITS[name] = splits
        return fn

    return deco


def list_datasets() -> list[str]:
    return sorted(DATASETS)


def build_dataset(cfg: DataConfig | dict, split: str, num_frames: int) -> torch.utils.data.Dataset:
    """The ``split`` of the dataset ``cfg.name`` (a ``data`` config section: a
    :class:`meteornet.config.DataConfig` or its dict), cached as ``cfg.cache`` says
    (``memory`` | ``none`` | a folder). The builder receives the ``DataConfig``."""
    from .pipeline.wrappers import NoFeatures, PointSubsets, RigidBackwardFlows

    cfg = data_config(cfg)
    name = cfg.name
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; available: {', '.join(list_datasets())}")
    spec = DATASETS[name]
    ds = _cached(spec.function(spec.builder)(cfg, split, num_frames), cfg.cache, cfg.root)
    draw = getattr(ds, "draw_points", None)
    if cfg.backward_flow == "icp":  # chained grouping's flows estimated from the clouds, kept as cfg.cache says;
        # on a pool of points (below) once, from the whole pool, as an odometry runs on the whole sweep
        ds = RigidBackwardFlows(ds, "memory" if cfg.root and cfg.cache != "none" else cfg.cache)  # real data: in memory
    # items that hold a pool of points per frame (generated ``pool``): draw num_points of them
    ds = ds if draw is None else PointSubsets(ds, draw, cfg.data_seed)
    if cfg.flow_ego == "remove":  # the second frame in the first's coordinates, the residual flow
        from .pipeline.ego import EgoRemoved

        if num_frames not in (2, 3):
            raise ValueError(f"data.flow_ego: remove is for scene flow of 2 or 3 frames; this run has {num_frames} frames")
        ds = EgoRemoved(ds)
    return NoFeatures(ds) if cfg.features == "drop" else ds


def _cached(ds: torch.utils.data.Dataset, cache: str | None, root) -> torch.utils.data.Dataset:
    from .pipeline.wrappers import Clips, DiskCache, LastFrames, MemoryCache

    if isinstance(ds, Clips) or not hasattr(ds, "describe") or cache in (None, "none") or root:
        return ds
    # the cache holds the generated sequences whole, so that runs of fewer frames
    # (LastFrames of the same sequences) share it instead of generating them again
    last = ds.num_frames if isinstance(ds, LastFrames) else None
    inner = ds.dataset if last is not None else ds
    if not hasattr(inner, "describe"):
        inner, last = ds, None
    cached = MemoryCache(inner) if cache == "memory" else DiskCache(inner, cache)
    return cached if last is None else LastFrames(cached, last)
