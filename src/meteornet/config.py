"""Run configurations: YAML files (or shipped presets) merged over defaults, with dotted
command-line overrides, validated, and stored as plain dicts in every checkpoint.

A configuration has these sections (see ``DEFAULTS`` for every key)::

    name: flow-synthetic-quick   # names the run folder
    task: flow                   # cls | seg | flow
    seed: 0
    num_frames: 3                # given to the model (if it takes it) and the data
    model: {name: meteornet_flow, ...}      # create_model(name, **rest)
    data:  {name: synthetic_flow, ...}      # meteornet.data.build_dataset
    train: {epochs, batch_size, lr, ...}
    eval:  {split, batch_size}
    log:   {progress, tensorboard, csv}
    out_dir: runs/{name}

Overrides are ``section.key=value`` with YAML values (``train.lr=1e-3``,
``model.npoints=[512,128,32,8]``, ``data.params.noise=0.0``). Unknown keys are errors
that name the key and its closest valid spelling.
"""

from __future__ import annotations

import copy
import difflib
import re
from importlib import resources
from pathlib import Path
from typing import Any

TASKS = ("cls", "seg", "flow")

DEFAULTS: dict[str, Any] = {
    "name": "run",
    "task": None,
    "seed": 0,
    "num_frames": None,
    "out_dir": "runs/{name}",
    "model": {"name": None},
    "data": {
        "name": None,
        "root": None,  # folder of a prepared real dataset
        "train_size": None,  # generated datasets: sequences per split
        "val_size": None,
        "test_size": None,
        "data_seed": 0,
        "ignore_index": -1,  # seg: the label of points left out of the loss and the metrics  # which generated dataset (independent of the training seed)
        "params": {},  # the dataset's own options (e.g. num_points, noise)
        "clip_stride": 1,  # classification: training clips of num_frames frames at this stride (evaluation: every clip)
        "augment": {},  # see meteornet.data.transforms.Augment
        "cache": "memory",  # memory | none | a folder (items written once, read after)
        "resample": "epoch",  # real datasets' training points: a fresh subset per epoch (the originals) | fixed
    },
    "train": {
        "epochs": 10,
        "batch_size": 8,
        "lr": 1e-3,
        "lr_decay": 0.7,
        "decay_samples": 200_000,  # lr x lr_decay every this many training samples
        "lr_min": 1e-5,
        "bn_momentum": 0.1,  # BatchNorm momentum: a number, or "original" (0.5 halved every decay_samples, >= 0.01)
        "weight_decay": 0.0,
        "grad_clip": None,
        "num_workers": 0,
        "checkpoint_every": 0,  # also checkpoint every this many steps (0: at epoch ends only)
        "eval_every": 1,  # epochs
        "deterministic": False,
        "threads": None,  # torch threads (None: leave as is)
        "device": "auto",  # auto | cpu | cuda | cuda:N
        "class_weights": "auto",  # seg: 1/log(1.2 + freq) from the training labels; or none
        "init_from": None,  # a checkpoint whose model weights start this run (fine-tuning)
        "sync_bn": True,  # under torchrun: BatchNorm statistics over all processes
        "max_steps": None,  # stop after this many optimizer steps (tests, smoke runs)
    },
    "eval": {"split": "test", "batch_size": None,
             "absent_classes": "predicted"},  # seg: classes absent from the truth: predicted -> 0 | all (the released Synthia eval) | skip
    "log": {"progress": "auto", "tensorboard": "auto", "csv": True},
}

PRESET_DIR = "presets"


class ConfigError(ValueError):
    """A configuration that cannot run: names the key and what is wrong."""


def list_presets() -> list[str]:
    folder = resources.files("meteornet") / PRESET_DIR
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


_EXP = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


def _numbers(x: Any) -> Any:
    """YAML 1.1 reads ``5e-4`` (no dot) as a string: read it as the number it means."""
    if isinstance(x, str) and _EXP.match(x):
        return float(x)
    if isinstance(x, dict):
        return {k: _numbers(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_numbers(v) for v in x]
    return x


def _read_yaml(text: str, source: str) -> dict[str, Any]:
    import yaml

    try:
        data = _numbers(yaml.safe_load(text))
    except yaml.YAMLError as e:
        raise ConfigError(f"{source} is not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source} must hold a mapping of sections, got {type(data).__name__}")
    return data


def read_preset(name: str) -> dict[str, Any]:
    folder = resources.files("meteornet") / PRESET_DIR
    f = folder / f"{name}.yaml"
    if not f.is_file():
        close = difflib.get_close_matches(name, list_presets(), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(f"unknown preset {name!r}{hint}; presets: {', '.join(list_presets())}")
    return _read_yaml(f.read_text(), f"preset {name}")


def _merge(base: dict, top: dict, path: str, strict: bool) -> dict:
    out = copy.deepcopy(base)
    for k, v in top.items():
        key = f"{path}{k}"
        if strict and k not in base:
            close = difflib.get_close_matches(str(k), [str(b) for b in base], n=1)
            hint = f" (did you mean {path}{close[0]}?)" if close else ""
            raise ConfigError(f"unknown config key {key!r}{hint}")
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            # model / data.params / data.augment are free-form: checked by their builders
            free = key in ("model", "data.params", "data.augment")
            out[k] = _merge(base[k], v, f"{key}.", strict and not free)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    import yaml

    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    key, _, raw = text.partition("=")
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r} has an empty key")
    try:
        value = _numbers(yaml.safe_load(raw)) if raw.strip() else None
    except yaml.YAMLError as e:
        raise ConfigError(f"override {text!r}: the value is not valid YAML: {e}") from None
    return key.split("."), value


def _nest(keys: list[str], value: Any) -> dict:
    out: Any = value
    for k in reversed(keys):
        out = {k: out}
    return out


def resolve_config(
    config: str | Path | dict | None = None, *, preset: str | None = None, overrides: list[str] | tuple[str, ...] = ()
) -> dict[str, Any]:
    """Defaults <- preset <- config file (or dict) <- overrides, then validated."""
    cfg = copy.deepcopy(DEFAULTS)
    layers: list[tuple[dict, str]] = []
    if preset is not None:
        layers.append((read_preset(preset), f"preset {preset}"))
    if isinstance(config, dict):
        layers.append((config, "config"))
    elif config is not None:
        p = Path(config)
        if p.is_dir():
            raise ConfigError(f"config file {p} is a folder; expected a YAML file")
        if not p.is_file():
            raise ConfigError(f"config file {p} does not exist")
        layers.append((_read_yaml(p.read_text(), str(p)), str(p)))
    for o in overrides:
        keys, value = parse_override(o)
        layers.append((_nest(keys, value), f"override {o}"))
    for layer, source in layers:
        try:
            cfg = _merge(cfg, layer, "", strict=True)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None
    validate_config(cfg)
    return cfg


def validate_config(cfg: dict[str, Any]) -> None:
    if cfg["task"] not in TASKS:
        raise ConfigError(f"task must be one of {', '.join(TASKS)}, got {cfg['task']!r}")
    if not cfg["model"].get("name"):
        raise ConfigError("model.name is missing")
    if not cfg["data"].get("name"):
        raise ConfigError("data.name is missing")
    nf = cfg["num_frames"]
    if not isinstance(nf, int) or isinstance(nf, bool) or nf < 1:
        raise ConfigError(f"num_frames must be an integer >= 1, got {nf!r}")
    t = cfg["train"]
    for key in ("epochs", "batch_size"):
        if not isinstance(t[key], int) or t[key] < 1:
            raise ConfigError(f"train.{key} must be an integer >= 1, got {t[key]!r}")
    for key in ("lr", "lr_decay", "decay_samples", "lr_min"):
        if not isinstance(t[key], (int, float)) or t[key] <= 0:
            raise ConfigError(f"train.{key} must be a positive number, got {t[key]!r}")
    bm = t["bn_momentum"]
    if bm != "original" and (isinstance(bm, bool) or not isinstance(bm, (int, float)) or not 0 <= bm <= 1):
        raise ConfigError(f"train.bn_momentum must be a number in [0, 1] or 'original', got {bm!r}")
    if not isinstance(t["num_workers"], int) or t["num_workers"] < 0:
        raise ConfigError(f"train.num_workers must be an integer >= 0, got {t['num_workers']!r}")
    if not isinstance(t["checkpoint_every"], int) or t["checkpoint_every"] < 0:
        raise ConfigError(f"train.checkpoint_every must be an integer >= 0, got {t['checkpoint_every']!r}")
    if t["class_weights"] not in ("auto", "none"):
        raise ConfigError(f"train.class_weights must be 'auto' or 'none', got {t['class_weights']!r}")
    if cfg["data"]["resample"] not in ("epoch", "fixed"):
        raise ConfigError(f"data.resample must be 'epoch' (a fresh point subset per epoch) or 'fixed', "
                          f"got {cfg['data']['resample']!r}")
    if cfg["eval"]["absent_classes"] not in ("predicted", "all", "skip"):
        raise ConfigError(f"eval.absent_classes must be predicted, all or skip, got {cfg['eval']['absent_classes']!r}")
    if cfg["eval"]["split"] not in ("train", "val", "test"):
        raise ConfigError(f"eval.split must be train, val or test, got {cfg['eval']['split']!r}")


def run_dir(cfg: dict[str, Any]) -> Path:
    return Path(str(cfg["out_dir"]).format(name=cfg["name"]))


def to_yaml(cfg: dict[str, Any]) -> str:
    import yaml

    return yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None)
