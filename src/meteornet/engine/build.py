"""Building a run from its configuration: the network, the data loaders and sampler, the
device, the learning-rate and BatchNorm-momentum schedules. Used by :func:`fit`,
:func:`meteornet.engine.run.load_run`, the CLI and the benchmarks."""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from ..config import DataConfig, RunConfig, TrainConfig
from ..models import create_model, model_defaults, model_info
from ..models.registry import check_model_task


def build_model(rc: RunConfig) -> nn.Module:
    """``create_model(model.name, **rest)`` of the run's typed configuration, with its
    ``num_frames`` given to models that take it (and checked against those that take a fixed
    number). A configuration dict (config.yaml, a checkpoint's) becomes typed at that boundary:
    ``build_model(as_run_config(cfg))``."""
    if not isinstance(rc, RunConfig):
        raise TypeError(f"build_model takes a RunConfig (as_run_config(cfg) of a dict), got {type(rc).__name__}")
    m = dict(rc.model)
    name = m.pop("name")
    defaults = model_defaults(name)
    info = model_info(name)
    if rc.task:
        check_model_task(name, rc.task)
    T = rc.num_frames
    if "num_frames" in defaults:
        if m.setdefault("num_frames", T) != T:
            raise ValueError(f"model.num_frames={m['num_frames']} disagrees with num_frames={T}")
    model = create_model(name, **m)
    fixed = info.frames if info.frames is not None else getattr(model, "num_frames", None)
    if fixed is not None and fixed != T:
        raise ValueError(f"{name} takes {fixed} frame(s); set num_frames={fixed} (got {T})")
    return model


def check_flow_reference(model: nn.Module, dataset: torch.utils.data.Dataset) -> None:
    """Refuse a scene-flow model whose reference frame is not the one the dataset's flow
    belongs to (``model.reference`` vs the dataset's ``reference``): it would be trained or
    scored against another frame's flow."""
    want, have = getattr(dataset, "reference", None), getattr(model, "reference", None)
    if want is not None and have is not None and want != have:
        raise ValueError(f"{type(dataset).__name__}'s flow is that of its {want.replace('_', '-')} frame "
                         f"(reference={want!r}), the model estimates it for its {have.replace('_', '-')} frame; "
                         f"set model.reference={want}")


class EpochSampler(DistributedSampler):
    """A :class:`DistributedSampler` (one process: ``num_replicas=1``) that yields
    ``(index, epoch)`` keys for :class:`meteornet.data.registry.EpochItems` and can skip
    the first ``start`` samples of its epoch (resuming mid-epoch)."""

    def __init__(self, dataset, num_replicas: int, rank: int, shuffle: bool, seed: int, drop_last: bool):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed, drop_last=drop_last)
        self.start = 0

    def __iter__(self):
        keys = [(int(i), self.epoch) for i in super().__iter__()]
        return iter(keys[self.start :])

    def __len__(self) -> int:
        return self.num_samples - self.start


def _collate(items: list[dict]) -> dict:
    return torch.utils.data.default_collate(items)


def make_loader(dataset, batch_size: int, sampler=None, num_workers: int = 0, drop_last: bool = False) -> DataLoader:
    """A DataLoader of ``dataset`` that never draws from the global RNG (the order is the
    sampler's)."""
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, shuffle=False, num_workers=num_workers,
                      collate_fn=_collate, drop_last=drop_last, persistent_workers=num_workers > 0,
                      generator=torch.Generator().manual_seed(0))


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def _said(what: str, value: object) -> str:
    """How the user wrote it: ``--device gpu`` for an option, ``train.device=gpu`` for a key."""
    return f"{what} {value}" if what.startswith("-") else f"{what}={value}"


def resolve_device(name: str | torch.device, what: str = "train.device") -> torch.device:
    """``auto`` (CUDA if available), ``cpu``, ``cuda``, ``cuda:N``; ValueError naming ``what``
    (the option the user set) for a name that is not a device, and for CUDA where there is none."""
    if isinstance(name, torch.device):
        dev = name
    elif name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        try:
            dev = torch.device(str(name).strip().lower())
        except (RuntimeError, TypeError, ValueError):
            dev = None
        if dev is None or dev.type not in ("cpu", "cuda"):
            raise ValueError(f"{_said(what, name)} is not a device meteornet runs on: use auto, cpu, cuda or cuda:N")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch is a CPU build" if torch.version.cuda is None else "no CUDA device is visible"
            raise ValueError(f"{_said(what, name)} asks for CUDA, which is not available here ({why}): use cpu or auto")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"{_said(what, name)}: this machine has {torch.cuda.device_count()} CUDA device(s), 0 to "
                             f"{torch.cuda.device_count() - 1}")
    return dev


def lr_factor(step: int, train: TrainConfig, world_size: int = 1, steps_per_epoch: int = 1) -> float:
    """The learning rate at optimizer step ``step`` over ``train.lr`` (``train``: the run's
    ``train`` section). ``lr_schedule: step``, the original MeteorNet schedule: x ``lr_decay``
    every ``decay_samples`` training samples, never below ``lr_min``. ``warmup_multistep``,
    P4Transformer's / PSTNet's ``WarmupMultiStepLR`` stepped every iteration: linear from 1e-5 to 1
    over ``warmup_epochs`` epochs of ``steps_per_epoch`` steps, times ``lr_decay`` for each of
    ``lr_milestones`` (epochs) passed."""
    t = train
    if t.lr_schedule == "warmup_multistep":
        warm = t.warmup_epochs * steps_per_epoch
        factor = 1.0 if step >= warm else 1e-5 * (1 - step / warm) + step / warm
        return factor * t.lr_decay ** sum(step >= m * steps_per_epoch for m in t.lr_milestones)
    samples = step * t.batch_size * world_size
    return max(t.lr_decay ** (samples // t.decay_samples), t.lr_min / t.lr)


def bn_momentum(step: int, train: TrainConfig, world_size: int = 1) -> float:
    """BatchNorm momentum at ``step``: a number from ``train.bn_momentum`` as given, or
    ``"original"``, the schedule of the original PointNet++ / FlowNet3D / MeteorNet code
    (TF decay ``min(0.99, 1 - 0.5 * 0.5^(samples // decay_samples))``, i.e. a PyTorch
    momentum of 0.5, halved every ``decay_samples`` training samples, never below 0.01;
    ``train``: the run's ``train`` section)."""
    t = train
    if t.bn_momentum != "original":
        return float(t.bn_momentum)
    samples = step * t.batch_size * world_size
    return max(0.01, 0.5 * 0.5 ** (samples // t.decay_samples))


def set_bn_momentum(model: torch.nn.Module, momentum: float) -> None:
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = momentum


def check_eval_split(rc: RunConfig) -> None:
    """The split of the final evaluation exists: refused before training otherwise (it used
    to skip the evaluation silently and write no results.json)."""
    split = rc.eval.split
    if has_split(rc.data, split):
        return
    if rc.data.root:
        from ..data.registry import dataset_splits

        have = dataset_splits(rc.data)
        raise ValueError(f"eval.split={split}, but {rc.data.name} has the splits {', '.join(have)}: set eval.split to "
                         f"one of them")
    raise ValueError(f"eval.split={split}, but the generated data has no {split} split (data.{split}_size is not set): "
                     f"set data.{split}_size or eval.split")


def checkpoint_protocol(rc: RunConfig) -> str:
    """How best.pt is chosen, in words, for results.json and the tables (``eval.protocol``)."""
    if rc.eval.protocol == "best-test-epoch":
        return "best-test-epoch (the test split chose the checkpoint)"
    return "validation" if has_split(rc.data, "val") else "last epoch (no validation split)"


def has_split(data: DataConfig, split: str) -> bool:
    from ..data.registry import dataset_splits

    if data.root:
        return split in dataset_splits(data)
    return bool(getattr(data, f"{split}_size"))
