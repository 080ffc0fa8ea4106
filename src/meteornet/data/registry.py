"""Datasets by name, for the engine: ``build_dataset(data_config, split, num_frames, seed)``.

Every dataset yields dicts of tensors with named keys: ``points (T, N, 3)``, optional
``features (T, N, C)``, the task's targets (``label`` / ``labels (T, N)`` / ``flow (N, 3)``
and ``mask (N,)``), optional ``backward_flow (T, N, 3)``, and ``sequence_id``.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..utils.atomic import atomic_savez
from .transforms import Augment, sample_rng

_BUILDERS: dict[str, Callable[..., torch.utils.data.Dataset]] = {}
#: the task each dataset serves
DATASET_TASKS: dict[str, str] = {}
#: the splits of real datasets that do not have all three (no validation split: best.pt = last.pt)
DATASET_SPLITS: dict[str, tuple[str, ...]] = {
    "msr_action": ("train", "test"),
    "kitti_meteornet": ("train", "test"),
    "kitti_flownet3d": ("test",),
    "flyingthings3d_flownet3d": ("train", "test"),
    "hplflownet": ("train", "test"),
    "kitti_seg": ("train", "val"),
    "flyingthings3d_meteornet": ("train", "test"),
}


def class_names(name: str) -> tuple[str, ...] | None:
    """The class names of a classification / segmentation dataset, in label order (None when
    the dataset has none, e.g. scene flow, or labels without names)."""
    if name == "synthetic_seg":
        from .synthetic_seg import CLASSES
    elif name == "synthia":
        from .synthia import CLASSES
    elif name == "kitti_seg":
        from .kitti import CLASSES
    elif name == "synthetic_action":
        from .synthetic_action import ACTIONS as CLASSES
    else:
        return None
    return tuple(CLASSES)


def dataset_splits(cfg: dict) -> tuple[str, ...]:
    """The splits a real dataset's ``data`` section has (no "val": ``best.pt`` = ``last.pt``).
    Synthia trains on train + 05-FOG by default (the original's ``trainval_raw.txt``), so its
    validation split exists only with ``data.params.train_split: train``."""
    if cfg.get("name") == "synthia":
        held_out = (cfg.get("params") or {}).get("train_split", "trainval") == "train"
        return ("train", "val", "test") if held_out else ("train", "test")
    return DATASET_SPLITS.get(cfg.get("name"), ("train", "val", "test"))


def register_dataset(name: str, task: str):
    def deco(fn):
        _BUILDERS[name] = fn
        DATASET_TASKS[name] = task
        return fn

    return deco


def list_datasets() -> list[str]:
    return sorted(_BUILDERS)


def _dataclass_config(cls, params: dict, name: str):
    import dataclasses

    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - fields)
    if unknown:
        raise ValueError(f"data.params of {name} has no option(s) {', '.join(unknown)}; options: {', '.join(sorted(fields))}")
    return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items()})


def _size(cfg: dict, split: str) -> int:
    n = cfg.get(f"{split}_size")
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"data.{split}_size must be a positive integer for the generated dataset {cfg['name']}, got {n!r}")
    return n


@register_dataset("synthetic_flow", "flow")
def _synthetic_flow(cfg: dict, split: str, num_frames: int):
    from .synthetic_flow import FlowSceneConfig, SyntheticFlow

    params = {"num_frames": num_frames, **cfg.get("params", {})}
    ds = SyntheticFlow(split, _size(cfg, split), cfg.get("data_seed", 0), _dataclass_config(FlowSceneConfig, params, cfg["name"]))
    return LastFrames(ds, num_frames)


@register_dataset("synthetic_seg", "seg")
def _synthetic_seg(cfg: dict, split: str, num_frames: int):
    from .synthetic_seg import SegSceneConfig, SyntheticSeg

    params = {"num_frames": num_frames, **cfg.get("params", {})}
    ds = SyntheticSeg(split, _size(cfg, split), cfg.get("data_seed", 0), _dataclass_config(SegSceneConfig, params, cfg["name"]))
    return LastFrames(ds, num_frames)


class LastFrames(torch.utils.data.Dataset):
    """The last ``num_frames`` frames of longer generated sequences: with
    ``data.params.num_frames`` fixed, runs at 1, 2, 3 ... frames see the same scenes and
    the same newest / reference frames, with more or less past (a fair comparison)."""

    FRAME_KEYS = ("points", "features", "labels", "backward_flow", "instance", "object_id")

    def __init__(self, dataset: torch.utils.data.Dataset, num_frames: int):
        total = dataset.config.num_frames
        if num_frames > total:
            raise ValueError(f"num_frames={num_frames} exceeds the generated sequences' data.params.num_frames={total}")
        self.dataset, self.num_frames, self.total = dataset, num_frames, total

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = self.dataset[i]
        if self.num_frames == self.total:
            return item
        return {k: (v[self.total - self.num_frames :] if k in self.FRAME_KEYS else v) for k, v in item.items()}

    def describe(self) -> dict:
        return {**self.dataset.describe(), "last_frames": self.num_frames}

    @property
    def protocol(self) -> str | None:
        return getattr(self.dataset, "protocol", None)

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "num_frames", "total"):
            raise AttributeError(name)
        return getattr(self.dataset, name)


@register_dataset("synthetic_action", "cls")
def _synthetic_action(cfg: dict, split: str, num_frames: int):
    from .synthetic_action import ActionConfig, SyntheticAction

    params = dict(cfg.get("params", {}))
    seq = _dataclass_config(ActionConfig, params, cfg["name"])
    if num_frames > seq.num_frames:
        raise ValueError(f"clips of {num_frames} frames need sequences of at least as many; data.params.num_frames is {seq.num_frames}")
    base = SyntheticAction(split, _size(cfg, split), cfg.get("data_seed", 0), seq)
    stride = cfg.get("clip_stride", 1) if split == "train" else 1  # evaluation: every clip, as the protocol
    return Clips(MemoryCache(base), num_frames, stride)


@register_dataset("msr_action", "cls")
def _msr_action(cfg: dict, split: str, num_frames: int):
    from .msr_action import MSRAction3D

    if not cfg.get("root"):
        raise ValueError("msr_action needs data.root: a folder made by `meteornet data prepare msr_action`")
    params = _params(cfg, {"num_points", "allow_pickle", "pad_short"})
    if split not in DATASET_SPLITS["msr_action"]:
        raise ValueError("msr_action has no validation split (subjects 1-5 train, 6-10 test)")
    return MSRAction3D(cfg["root"], split, num_frames, seed=cfg.get("data_seed", 0), **params)


def _root(cfg: dict) -> str:
    if not cfg.get("root"):
        raise ValueError(f"{cfg['name']} needs data.root: the folder of the released files")
    return cfg["root"]


def _params(cfg: dict, known: set[str]) -> dict:
    params = dict(cfg.get("params", {}))
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"data.params of {cfg['name']} has no option(s) {', '.join(unknown)}; options: {', '.join(sorted(known))}")
    return params


@register_dataset("flyingthings3d_flownet3d", "flow")
def _ft3d(cfg: dict, split: str, num_frames: int):
    from .scene_flow_files import FlyingThings3DFlowNet3D

    if num_frames != 2:
        raise ValueError("FlowNet3D's FlyingThings3D files hold 2 frames: num_frames must be 2")
    return FlyingThings3DFlowNet3D(_root(cfg), split, seed=cfg.get("data_seed", 0), **_params(cfg, {"num_points", "color", "skip_known_bad", "eval_sampling"}))


@register_dataset("kitti_flownet3d", "flow")
def _kitti_fn3d(cfg: dict, split: str, num_frames: int):
    from .scene_flow_files import KITTIFlowNet3D

    if num_frames != 2:
        raise ValueError("FlowNet3D's KITTI files hold 2 frames: num_frames must be 2")
    return KITTIFlowNet3D(_root(cfg), split, seed=cfg.get("data_seed", 0), **_params(cfg, {"num_points", "names"}))


@register_dataset("kitti_meteornet", "flow")
def _kitti_mn(cfg: dict, split: str, num_frames: int):
    from .scene_flow_files import KITTIMultiFrame

    return KITTIMultiFrame(_root(cfg), split, num_frames, seed=cfg.get("data_seed", 0),
                           **_params(cfg, {"num_points", "names", "num_train"}))


@register_dataset("flyingthings3d_meteornet", "flow")
def _ft3d_mn(cfg: dict, split: str, num_frames: int):
    from .scene_flow_files import FlyingThings3DMultiFrame

    return FlyingThings3DMultiFrame(_root(cfg), split, num_frames, seed=cfg.get("data_seed", 0), **_params(cfg, {"num_points"}))


@register_dataset("synthia", "seg")
def _synthia(cfg: dict, split: str, num_frames: int):
    from .synthia import Synthia4D

    return Synthia4D(_root(cfg), split, num_frames, seed=cfg.get("data_seed", 0), ignore_index=cfg.get("ignore_index", -1),
                     **_params(cfg, {"num_points", "file_list", "flow_root", "rgb", "train_split"}))


@register_dataset("hplflownet", "flow")
def _hpl(cfg: dict, split: str, num_frames: int):
    from .scene_flow_files import HPLFlowNetFolders

    if num_frames != 2:
        raise ValueError("HPLFlowNet-style folders hold 2 frames: num_frames must be 2")
    root = Path(_root(cfg))
    sub = {"train": "train", "val": "val", "test": "val"}[split] if (root / "train").is_dir() else None
    return HPLFlowNetFolders(root / sub if sub else root, seed=cfg.get("data_seed", 0),
                             **_params(cfg, {"num_points", "depth_cut", "remove_ground"}))


@register_dataset("kitti_seg", "seg")
def _kitti_seg(cfg: dict, split: str, num_frames: int):
    from .kitti import KITTISeg

    if split == "test":
        raise ValueError("kitti_seg has no test split with labels: evaluate on val (the paper's protocol)")
    return KITTISeg(_root(cfg), split, num_frames, seed=cfg.get("data_seed", 0), ignore_index=cfg.get("ignore_index", -1),
                    **_params(cfg, {"num_points", "split_file"}))


class Clips(torch.utils.data.Dataset):
    """Every clip of ``num_frames`` consecutive frames at ``stride`` of each sequence, as the
    MSRAction3D protocol: item ``k`` is ``(sequence, start)`` of ``index_map[k]``, with the
    sequence's ``sequence_id`` (for clip-averaged sequence prediction) and ``clip_start``."""

    def __init__(self, sequences: torch.utils.data.Dataset, num_frames: int, stride: int = 1, lengths: list[int] | None = None):
        if num_frames < 1 or stride < 1:
            raise ValueError(f"clips need num_frames >= 1 and stride >= 1, got {num_frames}, {stride}")
        self.sequences, self.num_frames, self.stride = sequences, num_frames, stride
        if lengths is None:
            T = sequences[0]["points"].shape[0]
            lengths = [T] * len(sequences)
        self.index_map = [(s, t) for s, L in enumerate(lengths) for t in range(0, max(L - num_frames, 0) + 1, stride)]

    def __len__(self) -> int:
        return len(self.index_map)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        if not 0 <= k < len(self.index_map):
            raise IndexError(f"clip {k} out of range for {len(self.index_map)} clips")
        s, t = self.index_map[k]
        item = self.sequences[s]
        out = {key: v for key, v in item.items() if key != "points"}
        out["points"] = item["points"][t : t + self.num_frames]
        if out["points"].shape[0] < self.num_frames:  # a short sequence: repeat its last frame
            pad = out["points"][-1:].expand(self.num_frames - out["points"].shape[0], -1, -1)
            out["points"] = torch.cat([out["points"], pad])
        out["clip_start"] = torch.tensor(t)
        return out


class MemoryCache(torch.utils.data.Dataset):
    """Keeps every item made once in memory (each worker keeps its own)."""

    def __init__(self, dataset: torch.utils.data.Dataset):
        self.dataset, self._items = dataset, {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if i not in self._items:
            self._items[i] = self.dataset[i]
        return self._items[i]

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "_items"):
            raise AttributeError(name)
        return getattr(self.dataset, name)


class DiskCache(torch.utils.data.Dataset):
    """Writes every generated item once to ``root/<dataset hash>/<index>.npz`` (atomically)
    and reads it afterwards. The hash covers the dataset's ``describe()`` (split, size, seed,
    generator options), so another configuration never reads these files. A damaged file
    raises an error that names it."""

    def __init__(self, dataset: torch.utils.data.Dataset, root: str | os.PathLike):
        self.dataset = dataset
        desc = json.dumps({"class": type(dataset).__name__, **dataset.describe()}, sort_keys=True, default=str)
        self.folder = Path(root) / f"{type(dataset).__name__.lower()}-{hashlib.sha1(desc.encode()).hexdigest()[:16]}"
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = self.folder / "dataset.json"
        if not meta.exists():
            meta.write_text(desc)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        path = self.folder / f"{i:07d}.npz"
        if path.exists():
            try:
                with np.load(path, allow_pickle=False) as z:
                    return {k: torch.from_numpy(z[k]) for k in z.files}
            except Exception as e:  # noqa: BLE001 - zipfile / numpy raise many kinds
                raise ValueError(f"cached sample {path} is damaged ({type(e).__name__}: {e}); delete it to regenerate") from None
        item = self.dataset[i]
        atomic_savez(path, durable=False, **{k: v.numpy() for k, v in item.items()})  # a cache: regenerated if lost
        return item

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "folder"):
            raise AttributeError(name)
        return getattr(self.dataset, name)


class EpochItems(torch.utils.data.Dataset):
    """The training view of a dataset: key ``(index, epoch)`` (from
    :class:`meteornet.engine.EpochSampler`) gets the item augmented with the draw of
    ``(seed, epoch, index)``; a plain index gets the item unaugmented."""

    def __init__(self, dataset: torch.utils.data.Dataset, augment: Augment | None, seed: int, resample: str = "epoch"):
        if resample not in ("epoch", "fixed"):
            raise ValueError(f"data.resample must be 'epoch' or 'fixed', got {resample!r}")
        self.dataset, self.augment, self.seed = dataset, augment, seed
        # real datasets draw a fresh point subset each epoch (get_epoch); generated ones are new scenes already
        self._get_epoch = getattr(dataset, "get_epoch", None) if resample == "epoch" else None

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key) -> dict[str, torch.Tensor]:
        index, epoch = key if isinstance(key, tuple) else (key, None)
        item = self.dataset[index] if epoch is None or self._get_epoch is None else self._get_epoch(index, epoch)
        if self.augment is not None and epoch is not None:
            item = self.augment(item, sample_rng(self.seed, epoch, index))
        return item


def build_dataset(cfg: dict, split: str, num_frames: int) -> torch.utils.data.Dataset:
    """The ``split`` of the dataset ``cfg["name"]`` (a ``data`` config section), cached as
    ``cfg["cache"]`` says (``memory`` | ``none`` | a folder)."""
    name = cfg.get("name")
    if name not in _BUILDERS:
        raise ValueError(f"unknown dataset {name!r}; available: {', '.join(list_datasets())}")
    ds = _BUILDERS[name](cfg, split, num_frames)
    cache = cfg.get("cache", "memory")
    if isinstance(ds, Clips) or not hasattr(ds, "describe") or cache in (None, "none") or cfg.get("root"):
        return ds
    if cache == "memory":
        return MemoryCache(ds)
    return DiskCache(ds, cache)
