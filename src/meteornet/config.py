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

The schema is typed: :class:`RunConfig` and its section dataclasses give every key's type,
range or choices and default (``DEFAULTS`` is derived from them). :func:`resolve_config`
checks a configuration against them once, at the entry (``model.*`` against the registered
model's own options), and returns the plain dict that checkpoints store;
``RunConfig.from_dict`` gives the same values as attributes. Dataclasses rather than
OmegaConf: the checks need only the standard library, and the stored form stays a plain,
``weights_only``-loadable dict.
"""

from __future__ import annotations

import copy
import difflib
import re
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from .data.section import DataConfig
from .utils.schema import ConfigError, check_section
from .utils.schema import opt as _opt

__all__ = ["ConfigError", "DataConfig", "EvalConfig", "LogConfig", "RunConfig", "TrainConfig", "as_run_config",
           "check_schema", "resolve_config", "validate_config"]

TASKS = ("cls", "seg", "flow")


@dataclass
class TrainConfig:
    epochs: int = _opt(10, min=1)
    batch_size: int = _opt(8, min=1)
    lr: float = _opt(1e-3, gt=0)
    optimizer: Literal["adam", "sgd"] = _opt("adam", say="'adam' or 'sgd'")  # sgd: with momentum (P4Transformer's)
    momentum: float = _opt(0.9, min=0, max=1)  # sgd's
    # step: lr x lr_decay every decay_samples samples (MeteorNet's); warmup_multistep: linear from
    # lr x 1e-5 over warmup_epochs, then lr x lr_decay at each of lr_milestones (epochs), per step
    lr_schedule: Literal["step", "warmup_multistep"] = _opt("step", say="'step' or 'warmup_multistep'")
    lr_decay: float = _opt(0.7, gt=0)
    decay_samples: float = _opt(200_000, gt=0)  # lr x lr_decay every this many training samples
    lr_min: float = _opt(1e-5, gt=0)
    lr_milestones: list = _opt([])  # warmup_multistep: epochs at which lr x lr_decay
    warmup_epochs: float = _opt(0, min=0)  # warmup_multistep
    # BatchNorm momentum: a number, or "original" (0.5 halved every decay_samples, >= 0.01)
    bn_momentum: float | Literal["original"] = _opt(0.1, min=0, max=1)
    weight_decay: float = _opt(0.0, min=0)
    grad_clip: float | None = _opt(None, gt=0)
    num_workers: int = _opt(0, min=0)
    checkpoint_every: int = _opt(0, min=0)  # also checkpoint every this many steps (0: at epoch ends only)
    eval_every: int = _opt(1, min=1)  # epochs
    deterministic: bool = False
    threads: int | None = _opt(None, min=1)  # torch threads (None: leave as is)
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    class_weights: Literal["auto", "none"] = _opt("auto", say="'auto' or 'none'")  # seg: 1/log(1.2 + freq) from the training labels; or none
    init_from: str | None = None  # a checkpoint whose model weights start this run (fine-tuning)
    sync_bn: bool = True  # under torchrun: BatchNorm statistics over all processes
    max_steps: int | None = _opt(None, min=1)  # stop after this many optimizer steps (tests, smoke runs)
    compile: bool = False  # torch.compile the training step (a one-off 20-60 s on CPU; see docs/deploy.md)


@dataclass
class EvalConfig:
    split: Literal["train", "val", "test"] = "test"
    # which split chooses best.pt: the validation split (where the data has none: the last epoch),
    # or best-test-epoch, the test split every epoch, as PSTNet's / P4Transformer's papers report
    protocol: Literal["validation", "best-test-epoch"] = _opt("validation", say="'validation' or 'best-test-epoch'")
    batch_size: int | None = _opt(None, min=1)
    # seg: classes absent from the truth: predicted -> 0 | all (the released Synthia eval) | skip
    absent_classes: Literal["predicted", "all", "skip"] = "predicted"


@dataclass
class LogConfig:
    progress: bool | Literal["auto", "always", "never"] = "auto"
    tensorboard: bool | Literal["auto"] = "auto"
    csv: bool = True


@dataclass
class RunConfig:
    """The typed schema of a run configuration. :func:`resolve_config` checks every key of
    every section against it once (type, range, choices; unknown keys with the closest valid
    spelling) and returns the plain dict that checkpoints store; ``RunConfig.from_dict(cfg)``
    gives the same values as attributes. ``model`` is the network's own options, checked
    against :func:`meteornet.models.model_defaults` of ``model.name``."""

    name: str = "run"
    task: str | None = None  # cls | seg | flow (checked by validate_config)
    seed: int = 0
    num_frames: int | None = _opt(None, min=1)  # given to the model (if it takes it) and the data
    out_dir: str = "runs/{name}"
    model: dict = _opt({"name": None})
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    log: LogConfig = field(default_factory=LogConfig)

    @classmethod
    def from_dict(cls, cfg: dict[str, Any]) -> "RunConfig":
        check_schema(cfg)
        return cls(**{k: _SECTIONS[k](**v) if k in _SECTIONS else v for k, v in cfg.items()})


_SECTIONS = {"data": DataConfig, "train": TrainConfig, "eval": EvalConfig, "log": LogConfig}

DEFAULTS: dict[str, Any] = asdict(RunConfig())


def as_run_config(cfg: "RunConfig | dict[str, Any]") -> RunConfig:
    """The typed view of a configuration: a :class:`RunConfig` as is; a dict (a resolved
    configuration, or one a checkpoint stored, which may predate keys added since) over the
    defaults, checked by :func:`check_schema`."""
    if isinstance(cfg, RunConfig):
        return cfg
    return RunConfig.from_dict(_merge(DEFAULTS, cfg, "", strict=False))


def check_schema(cfg: dict[str, Any]) -> None:
    """Every key of ``cfg`` against :class:`RunConfig` (see there); raises ConfigError naming
    the key, what it must be and what it is."""
    check_section(RunConfig, cfg, "", skip=tuple(_SECTIONS))
    for k, c in _SECTIONS.items():
        check_section(c, cfg.get(k, {}), f"{k}.")


PRESET_DIR = "presets"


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
    """The checks of a resolved configuration, once, at the entry: the schema
    (:func:`check_schema`), then what a run needs (task, model, data, frames) and the model's
    own options against its registered defaults."""
    check_schema(cfg)
    if cfg["task"] not in TASKS:
        raise ConfigError(f"task must be one of {', '.join(TASKS)}, got {cfg['task']!r}")
    if not cfg["model"].get("name"):
        raise ConfigError("model.name is missing")
    if not cfg["data"].get("name"):
        raise ConfigError("data.name is missing")
    nf = cfg["num_frames"]
    if not isinstance(nf, int) or isinstance(nf, bool) or nf < 1:
        raise ConfigError(f"num_frames must be an integer >= 1, got {nf!r}")
    _check_model_options(cfg["model"], cfg["task"])
    ms = cfg["train"]["lr_milestones"]
    if (any(not isinstance(m, (int, float)) or isinstance(m, bool) or m < 0 for m in ms)
            or list(ms) != sorted(ms)):
        raise ConfigError(f"train.lr_milestones must be epochs >= 0 in increasing order, got {ms!r}")
    from .data.registry import DATASET_TASKS

    serves = DATASET_TASKS.get(cfg["data"]["name"])
    if serves is not None and serves != cfg["task"]:
        raise ConfigError(f"data.name {cfg['data']['name']} serves the {serves} task; the configuration's task is {cfg['task']}")


def _check_model_options(model: dict[str, Any], task: str) -> None:
    """``model.*`` keys against the registered model's options (closest spelling named), after
    the model's task against the configuration's."""
    from .models.registry import check_model_task, list_models, model_defaults

    name = model["name"]
    if name not in list_models():
        close = difflib.get_close_matches(str(name), list_models(), n=1)
        raise ConfigError(f"model.name {name!r} is not a registered model" + (f" (did you mean {close[0]}?)" if close else "")
                          + f"; available: {', '.join(list_models())}")
    try:
        check_model_task(name, task)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    options = model_defaults(name)
    for k in model:
        if k != "name" and k not in options:
            close = difflib.get_close_matches(str(k), list(options), n=1)
            raise ConfigError(f"unknown config key 'model.{k}' for {name}" + (f" (did you mean model.{close[0]}?)" if close else "")
                              + f"; options: {', '.join(sorted(options))}")


def run_dir(cfg: "RunConfig | dict[str, Any]") -> Path:
    """The run folder a configuration names: ``out_dir`` with ``{name}`` filled in."""
    out, name = (cfg.out_dir, cfg.name) if isinstance(cfg, RunConfig) else (cfg["out_dir"], cfg["name"])
    return Path(str(out).format(name=name))


def to_yaml(cfg: dict[str, Any]) -> str:
    import yaml

    return yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None)
