"""Reading a ``data`` config section, for the datasets' builders: sizes of generated splits,
a generator's options as its config dataclass, the options a loader takes, the folder of a
prepared dataset. Every error names the key."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .section import DataConfig

import dataclasses


def split_size(cfg: "DataConfig", split: str) -> int:
    n = getattr(cfg, f"{split}_size")
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"data.{split}_size must be a positive integer for the generated dataset {cfg.name}, got {n!r}")
    return n


def dataclass_params(cls, params: dict, name: str):
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - fields)
    if unknown:
        raise ValueError(f"data.params of {name} has no option(s) {', '.join(unknown)}; options: {', '.join(sorted(fields))}")
    return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items()})


def known_params(cfg: "DataConfig", known: set[str]) -> dict:
    params = dict(cfg.params)
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"data.params of {cfg.name} has no option(s) {', '.join(unknown)}; options: {', '.join(sorted(known))}")
    return params


def need_root(cfg: "DataConfig") -> str:
    if not cfg.root:
        raise ValueError(f"{cfg.name} needs data.root: the folder of the released files")
    return cfg.root
