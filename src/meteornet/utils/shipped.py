"""Where the networks shipped inside the package live: ``pretrained:NAME`` in place of a
checkpoint path (every ``--checkpoint``, :func:`meteornet.engine.checkpoint.load_checkpoint`).
The table itself, and loading, is :mod:`meteornet.pretrained`."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

#: a checkpoint given as ``pretrained:NAME`` is the shipped network NAME
PREFIX = "pretrained:"

_DIR = Path(__file__).resolve().parents[1] / "pretrained"


def manifest() -> dict[str, dict[str, Any]]:
    """The shipped networks: name -> what ``meteornet pretrained`` lists (``manifest.json``)."""
    return json.loads((_DIR / "manifest.json").read_text())


def shipped_path(name: str) -> Path:
    """The checkpoint file of the shipped network ``name``; ``ValueError`` naming the shipped
    ones for any other name."""
    table = manifest()
    if name not in table:
        raise ValueError(f"no shipped network {name!r}; shipped: {', '.join(sorted(table)) or 'none'} "
                         "(meteornet pretrained lists them)")
    path = _DIR / table[name]["file"]
    if not path.is_file():
        raise FileNotFoundError(f"the shipped network {name}'s file {path} is missing from this installation")
    return path


def resolve_checkpoint(spec: str | os.PathLike) -> str | os.PathLike:
    """``pretrained:NAME`` -> the shipped file's path (a ``str``); any other value unchanged."""
    if isinstance(spec, str) and spec.startswith(PREFIX):
        return str(shipped_path(spec[len(PREFIX):]))
    return spec
