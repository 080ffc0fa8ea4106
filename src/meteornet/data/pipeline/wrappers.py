"""Dataset wrappers the registry and the engine put around a dataset: the last frames of
generated sequences, every clip of action sequences, memory and disk caches, and the
training view with per-epoch augmentation and resampling."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ...utils.atomic import atomic_savez
from .transforms import Augment, sample_rng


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


def _hashed_folder(root: str | os.PathLike, kind: str, desc: dict) -> Path:
    """``root/<kind>-<hash of desc>/`` (made, with the description in ``dataset.json``): a cache
    folder that another configuration never reads."""
    text = json.dumps({"class": kind, **desc}, sort_keys=True, default=str)
    folder = Path(root) / f"{kind.lower()}-{hashlib.sha1(text.encode()).hexdigest()[:16]}"
    folder.mkdir(parents=True, exist_ok=True)
    meta = folder / "dataset.json"
    if not meta.exists():
        meta.write_text(text)
    return folder


def _read_cached(path: Path, what: str, redo: str, keys: tuple[str, ...] | None = None) -> dict[str, torch.Tensor]:
    """The arrays of a cache file (``keys``: these, each required; default all), or an error that
    names it (``what``) and says to delete it to ``redo``."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: torch.from_numpy(z[k]) for k in (z.files if keys is None else keys)}
    except Exception as e:  # noqa: BLE001 - zipfile / numpy raise many kinds
        raise ValueError(f"{what} {path} is damaged ({type(e).__name__}: {e}); delete it to {redo}") from None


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
        self.folder = _hashed_folder(root, type(dataset).__name__, dataset.describe())

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        path = self.folder / f"{i:07d}.npz"
        if path.exists():
            return _read_cached(path, "cached sample", "regenerate")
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


class PointSubsets(torch.utils.data.Dataset):
    """``num_points`` of the points of every frame of items that hold more (a generated dataset's
    ``pool``): the same subset on every plain read (evaluation), a fresh one per epoch through
    :meth:`get_epoch` (training, ``data.resample: epoch``), as the real datasets' loaders draw
    from a whole sweep. A frame's draw is a function of (seed, item, frame, epoch), with the frame
    counted in the whole generated sequence, so runs of fewer frames see the same subsets of the
    frames they share. Per-point keys of the flow's reference frame (``T-2``) follow its subset."""

    FRAME_KEYS = LastFrames.FRAME_KEYS
    REFERENCE_KEYS = ("flow", "mask", "ego_flow", "moving")

    def __init__(self, dataset: torch.utils.data.Dataset, num_points: int, seed: int):
        if num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {num_points}")
        self.dataset, self.num_points, self.seed = dataset, num_points, seed
        # frames the wrapped view drops from the front of the generated sequences (LastFrames)
        self.offset = dataset.total - dataset.num_frames if isinstance(dataset, LastFrames) else 0

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.get_epoch(i, None)

    def get_epoch(self, i: int, epoch: int | None) -> dict[str, torch.Tensor]:
        """Item ``i`` with the subsets of ``epoch`` (None: the fixed ones)."""
        from .sampling import point_rng, resample_indices

        item = self.dataset[i]
        T, P = item["points"].shape[:2]
        if P < self.num_points:
            raise ValueError(f"item {i} holds {P} points per frame, fewer than the {self.num_points} to draw")
        picks = torch.stack([torch.from_numpy(np.sort(resample_indices(P, self.num_points, point_rng(
            self.seed, i, self.offset + t, epoch)))) for t in range(T)])
        out = {}
        for k, v in item.items():
            if k in self.FRAME_KEYS:
                out[k] = torch.stack([v[t, picks[t]] for t in range(T)])
            elif k in self.REFERENCE_KEYS:
                if T < 2:
                    raise ValueError(f"item {i} has {k!r} of frame T-2 but only {T} frame(s)")
                out[k] = v[picks[T - 2]]
            else:
                if v.ndim and v.shape[0] == P:
                    raise ValueError(f"PointSubsets does not know which frame the per-point key {k!r} belongs to")
                out[k] = v
        return out

    def describe(self) -> dict:
        return {**self.dataset.describe(), "subset_points": self.num_points}

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "num_points", "seed", "offset"):
            raise AttributeError(name)
        return getattr(self.dataset, name)


class RigidBackwardFlows(torch.utils.data.Dataset):
    """Items whose ``backward_flow`` is estimated from their clouds alone (``data.backward_flow:
    icp``): each frame's flow onto the frame before it is the rigid motion point-to-point ICP finds
    (:func:`meteornet.ops.rigid.rigid_backward_flow`, an odometry), as a user without flow labels
    feeds chained-flow grouping. Frame 0 (no earlier frame in the item) gets zeros, and so does
    the newest frame of a scene-flow item (its flow onto the reference frame is the inverse of
    the target). ``cache`` as ``data.cache``: a plain read (the same item every time) is estimated
    once and kept in memory (``"memory"``), written to a folder (for a dataset with ``describe()``;
    a folder is otherwise kept in memory) or estimated on every read (``"none"``); a fresh epoch
    draw (``get_epoch``) is estimated when read. The item's own ``backward_flow``, if any, is
    replaced."""

    def __init__(self, dataset: torch.utils.data.Dataset, cache: str | os.PathLike = "memory",
                 iters: int = 40, max_dist: float = 1.0):
        self.dataset, self.iters, self.max_dist = dataset, iters, max_dist
        self._draws = getattr(dataset, "get_epoch", None)
        self.folder, self._kept = None, None if cache in (None, "none") else {}
        if self._kept is not None and cache != "memory" and hasattr(dataset, "describe"):
            self.folder = _hashed_folder(cache, type(self).__name__, self.describe())

    def __len__(self) -> int:
        return len(self.dataset)

    def _estimate(self, item: dict[str, torch.Tensor]) -> torch.Tensor:
        from ...ops.rigid import rigid_backward_flow

        pts = item["points"]
        if pts.ndim != 3 or pts.shape[-1] != 3:
            raise ValueError(f"data.backward_flow=icp needs items with points (T, N, 3), got {tuple(pts.shape)}")
        flow = rigid_backward_flow(pts[None] if "flow" not in item else pts[None, :-1], self.iters, self.max_dist)[0]
        if "flow" in item:  # the newest frame's: never estimated (the inverse of the target)
            flow = torch.cat([flow, torch.zeros_like(pts[-1:])])
        return flow.to(pts.dtype)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = dict(self.dataset[i])
        if self._kept is not None and i in self._kept:
            item["backward_flow"] = self._kept[i]
            return item
        path = None if self.folder is None else self.folder / f"{i:07d}.npz"
        if path is not None and path.exists():
            item.update(_read_cached(path, "cached backward flow", "estimate it again", ("backward_flow",)))
            return item
        item["backward_flow"] = self._estimate(item)
        if path is not None:
            atomic_savez(path, durable=False, backward_flow=item["backward_flow"].numpy())  # regenerated if lost
        elif self._kept is not None:
            self._kept[i] = item["backward_flow"]
        return item

    def get_epoch(self, i: int, epoch: int | None) -> dict[str, torch.Tensor]:
        """Item ``i`` as the wrapped dataset draws it for ``epoch``, its backward flow estimated."""
        if self._draws is None or epoch is None:
            return self[i]
        item = dict(self._draws(i, epoch))
        item["backward_flow"] = self._estimate(item)
        return item

    def describe(self) -> dict:
        return {**self.dataset.describe(), "backward_flow": {"icp": {"iters": self.iters, "max_dist": self.max_dist}}}

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "iters", "max_dist", "folder", "_draws", "_kept"):
            raise AttributeError(name)
        return getattr(self.dataset, name)


class MappedItems(torch.utils.data.Dataset):
    """The items of ``dataset`` through ``fn`` (item -> item), in evaluation and in every training
    epoch's draw (``get_epoch``); every other attribute is the wrapped dataset's."""

    def __init__(self, dataset: torch.utils.data.Dataset, fn):
        self.dataset, self.fn = dataset, fn

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.fn(self.dataset[i])

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "fn"):
            raise AttributeError(name)
        inner = getattr(self.dataset, name)
        if name == "get_epoch":  # a training epoch's draw (EpochItems, PointSubsets): through fn too
            return lambda i, epoch: self.fn(inner(i, epoch))
        return inner


class NoFeatures(MappedItems):
    """The items without their ``features`` (``data.features: drop``): a network of xyz only
    (``model.in_channels: 0``) trained on data that has features, e.g. the ray-cast LiDAR's
    intensity, which means something else on every sensor."""

    def __init__(self, dataset: torch.utils.data.Dataset):
        super().__init__(dataset, _without_features)


def _without_features(item: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v for k, v in item.items() if k != "features"}
