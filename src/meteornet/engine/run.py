"""One way from a checkpoint to a usable run: :func:`load_run`.

``meteornet eval``, ``meteornet predict`` and the Python API all start from a checkpoint file
and need the same chain (stored configuration -> network -> weights -> device -> task with
its saved state); this module is that chain, reading the file once.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ..config import RunConfig, as_run_config
from .checkpoint import load_checkpoint, load_weights


@dataclass
class Run:
    """A trained run loaded from its checkpoint: ``model`` in eval mode on ``device``,
    its ``task`` (metrics, loss, saved state), its resolved ``config`` (the stored dict)
    with its typed view ``rc`` (a :class:`meteornet.config.RunConfig`: keys added since the
    checkpoint was written take their defaults) and the raw checkpoint ``state`` (epoch,
    history, ...)."""

    path: Path
    config: dict[str, Any]
    rc: RunConfig
    model: torch.nn.Module
    task: Any
    device: torch.device
    state: dict[str, Any]

    def dataset(self, split: str):
        """The run's dataset split, as its configuration builds it."""
        from ..data.registry import build_dataset

        if split not in ("train", "val", "test"):
            raise ValueError(f"split {split!r} is not a split: use train, val or test")
        return build_dataset(self.rc.data, split, self.rc.num_frames)


def load_run(path: str | os.PathLike, device: str | torch.device = "cpu", *, data_root: str | os.PathLike | None = None,
             data_root_name: str = "data_root") -> Run:
    """Read ``path`` once and return its :class:`Run`.

    ``device``: ``"cpu"``, ``"cuda"``, ``"auto"`` (CUDA if available) or a torch device.
    ``data_root``: the prepared dataset's folder when it has moved since training (refused for
    runs trained on generated data, which have no folder; ``data_root_name`` names the
    argument in the messages, e.g. ``--data-root``)."""
    from ..tasks import build_task
    from ..utils.shipped import resolve_checkpoint
    from .build import build_model, resolve_device

    path = resolve_checkpoint(path)  # pretrained:NAME -> the shipped file
    state = load_checkpoint(path)
    config = state["config"]
    rc = as_run_config(config)
    if data_root is not None:
        if not rc.data.root:
            raise ValueError(f"{data_root_name} does not apply: {path} was trained on generated data "
                             f"({rc.data.name}), which has no folder")
        from ..utils.paths import need_dir

        need_dir(data_root, data_root_name)
        config["data"]["root"] = rc.data.root = str(data_root)
    model = build_model(rc)
    load_weights(model, state, path)
    dev = resolve_device(device, "device")
    model.to(dev).eval()
    task = build_task(rc)
    task.load_state(state.get("extra", {}).get("task", {}))
    return Run(Path(path), config, rc, model, task, dev, state)
