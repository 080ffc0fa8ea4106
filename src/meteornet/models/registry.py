"""Named model configurations: ``create_model(name, **overrides)``, ``list_models()``."""

from __future__ import annotations

import fnmatch
import inspect
from collections.abc import Callable
from dataclasses import dataclass

from torch import nn

_REGISTRY: dict[str, Callable[..., nn.Module]] = {}


@dataclass(frozen=True)
class ModelInfo:
    """Registered facts about a model: the task it serves (``cls`` / ``seg`` / ``flow``, or
    ``toy`` for the grids-versus-points toys) and the number of frames it takes when fixed
    (None: ``num_frames`` is an option)."""

    task: str
    frames: int | None = None


_INFO: dict[str, ModelInfo] = {}


def register_model(fn: Callable[..., nn.Module] | None = None, *, task: str, frames: int | None = None):
    """Register a builder under its function name, with its :class:`ModelInfo`
    (``@register_model(task="seg")``); the builder's keyword defaults are the model's
    default configuration (the paper's / original code's hyperparameters)."""

    def deco(f: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if f.__name__ in _REGISTRY:
            raise ValueError(f"model {f.__name__!r} is registered twice")
        _REGISTRY[f.__name__] = f
        _INFO[f.__name__] = ModelInfo(task, frames)
        return f

    return deco if fn is None else deco(fn)


def model_info(name: str) -> ModelInfo:
    """The registered :class:`ModelInfo` of a model."""
    _lookup(name)
    return _INFO[name]


def check_model_task(name: str, task: str) -> None:
    """Refuse a model registered for another task than ``task`` (toy models serve any)."""
    info = model_info(name)
    if info.task != "toy" and info.task != task:
        raise ValueError(f"model {name} serves the {info.task} task; the configuration's task is {task}")


def list_models(pattern: str = "*") -> list[str]:
    """Registered names matching a shell-style ``pattern``, sorted."""
    return sorted(n for n in _REGISTRY if fnmatch.fnmatchcase(n, pattern))


def model_defaults(name: str) -> dict[str, object]:
    """The default configuration of a registered model."""
    fn = _lookup(name)
    return {k: p.default for k, p in inspect.signature(fn).parameters.items() if p.default is not inspect.Parameter.empty}


def _lookup(name: str) -> Callable[..., nn.Module]:
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r}; available: {', '.join(list_models())}")
    return _REGISTRY[name]


def create_model(name: str, **overrides: object) -> nn.Module:
    """Build a registered model; ``overrides`` replace entries of its default config.

    The resolved configuration is stored as ``model.config`` (a plain dict, with the
    name under ``"name"``), for checkpoints."""
    fn = _lookup(name)
    defaults = model_defaults(name)
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        raise ValueError(f"{name} has no option(s) {', '.join(unknown)}; options: {', '.join(sorted(defaults))}")
    config = {**defaults, **overrides}
    model = fn(**config)
    model.config = {"name": name, **config}  # type: ignore[assignment]
    return model


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
