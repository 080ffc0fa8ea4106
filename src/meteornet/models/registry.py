"""Named model configurations: ``create_model(name, **overrides)``, ``list_models()``."""

from __future__ import annotations

import fnmatch
import inspect
from collections.abc import Callable

from torch import nn

_REGISTRY: dict[str, Callable[..., nn.Module]] = {}


def register_model(fn: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
    """Register a builder under its function name; its keyword defaults are the model's
    default configuration (the paper's / original code's hyperparameters)."""
    if fn.__name__ in _REGISTRY:
        raise ValueError(f"model {fn.__name__!r} is registered twice")
    _REGISTRY[fn.__name__] = fn
    return fn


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
