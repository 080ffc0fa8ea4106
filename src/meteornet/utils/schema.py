"""Typed configuration sections: dataclasses whose fields carry their checks, and the check of a
section (a plain dict) against one. Used by :mod:`meteornet.config` (the run's schema) and by
:mod:`meteornet.data.section` (the ``data`` section, data's own)."""

from __future__ import annotations

import copy
import difflib
import functools
import types
from dataclasses import field, fields
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints


class ConfigError(ValueError):
    """A configuration that cannot run: names the key and what is wrong."""


def opt(default: Any = None, **check: Any) -> Any:
    """A field with a default and the checks of :func:`check_value` (``min``, ``gt``, ``max``, ``say``)."""
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=check)
    return field(default=default, metadata=check)


_TYPE_NAMES = {type(None): "null", int: "an integer", float: "a number", bool: "true/false", str: "a string",
               dict: "a mapping", list: "a list"}


@functools.cache
def _schema(cls: type) -> tuple[dict[str, Any], dict[str, Any]]:
    """A schema dataclass's resolved type hints and its fields by name (computed once)."""
    return get_type_hints(cls), {f.name: f for f in fields(cls)}


def _fits(value: Any, hint: Any) -> bool:
    origin = get_origin(hint)
    if origin is Literal:
        return isinstance(value, str) and value in get_args(hint)
    if origin in (Union, types.UnionType):
        return any(_fits(value, a) for a in get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, hint)


def _describe(hint: Any, check: dict) -> str:
    """What a value must be, in words: "an integer >= 1", "a positive number", "train, val or test"."""
    if get_origin(hint) is Literal:
        c = [str(a) for a in get_args(hint)]
        return c[0] if len(c) == 1 else ", ".join(c[:-1]) + " or " + c[-1]
    if get_origin(hint) in (Union, types.UnionType):
        return " or ".join(_describe(a, check) for a in get_args(hint) if a is not type(None)) + (
            " or null" if type(None) in get_args(hint) else "")
    if hint in (int, float):
        word = "an integer" if hint is int else "a number"
        if check.get("gt") == 0 and hint is float:
            return "a positive number"
        if "min" in check and "max" in check:
            return f"{word} in [{check['min']}, {check['max']}]"
        if "min" in check:
            return f"{word} >= {check['min']}"
        if "gt" in check:
            return f"{word} > {check['gt']}"
        return word
    return _TYPE_NAMES.get(hint, str(hint))


def check_value(path: str, value: Any, hint: Any, check: dict) -> None:
    bad = not _fits(value, hint)
    if not bad and isinstance(value, (int, float)) and not isinstance(value, bool):
        bad = (("min" in check and value < check["min"]) or ("gt" in check and not value > check["gt"])
               or ("max" in check and value > check["max"]))
    if bad:
        raise ConfigError(f"{path} must be {check.get('say') or _describe(hint, check)}, got {value!r}")


def check_section(cls: type, section: Any, prefix: str, skip: tuple[str, ...] = ()) -> None:
    """Every key of ``section`` against the dataclass ``cls`` (keys in ``skip`` are sections of
    their own); raises ConfigError naming the key, what it must be and what it is."""
    hints, known = _schema(cls)
    if not isinstance(section, dict):
        raise ConfigError(f"{prefix.rstrip('.')} must be a mapping, got {section!r}")
    for k, v in section.items():
        if k not in known:
            close = difflib.get_close_matches(str(k), list(known), n=1)
            raise ConfigError(f"unknown config key '{prefix}{k}'" + (f" (did you mean {prefix}{close[0]}?)" if close else ""))
        if k in skip:
            continue
        check_value(f"{prefix}{k}", v, hints[k], dict(known[k].metadata))
