"""The networks shipped inside the package (no download): their table, files and loading.

``meteornet pretrained`` lists them; every ``--checkpoint`` takes ``pretrained:NAME``; in Python::

    from meteornet import pretrained
    run = pretrained.load("flownet3d-synthetic-2f")   # what meteornet.engine.run.load_run returns
    run.model(points)                                 # (B, 2, N, 3) -> (B, N, 3) flow

Each entry says the task, the frames and classes, the input convention, how it was trained (the
preset, seed, command and time, so that it can be retrained) and its figures on real data, which
``tests/test_pretrained.py`` measures again on the real files of ``tests/data/real``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..utils.shipped import PREFIX, manifest, shipped_path

__all__ = ["PREFIX", "info", "load", "names", "path"]


def names() -> list[str]:
    """The shipped networks' names."""
    return sorted(manifest())


def info(name: str) -> dict[str, Any]:
    """What the table says of ``name`` (task, frames, inputs, preset, command, real-data figures)."""
    shipped_path(name)  # the name's error, and a file that is there
    return manifest()[name]


def path(name: str) -> Path:
    """The checkpoint file of ``name`` inside the installed package."""
    return shipped_path(name)


def load(name: str, device: str = "cpu"):
    """The shipped network ``name`` as :func:`meteornet.engine.run.load_run` returns a run (model in
    eval mode on ``device``, its configuration and task)."""
    from ..engine.run import load_run

    return load_run(shipped_path(name), device)
