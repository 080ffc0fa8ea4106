"""Checkpoints: atomic, resumable, loadable with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors and Python scalars / lists / dicts (no pickled
objects): the model, optimizer and scheduler states, epoch and step, the run's
configuration as a plain dict, the RNG states (torch, NumPy, Python ``random``) and the
library version. It is written to a temporary file in the same folder, flushed to disk
and renamed over the target, so a killed process leaves either the old or the new file,
never a half-written one.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__
from ..utils.atomic import atomic_write

FORMAT = 1


def _plain(x: Any) -> Any:
    """NumPy / tuples -> tensors / lists, so that ``weights_only`` loading accepts them."""
    if isinstance(x, np.ndarray):
        return torch.from_numpy(x.copy())
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state(legacy=False)
    return {
        "torch": torch.get_rng_state(),
        "numpy": _plain(np_state),
        "python": _plain(random.getstate()),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np_state = dict(state["numpy"])
    np_state["state"] = {k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in np_state["state"].items()}
    np.random.set_state(np_state)
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file beside ``path``, fsync, then rename over it."""
    return atomic_write(path, lambda f: torch.save(obj, f))


def save_checkpoint(
    path: str | os.PathLike,
    *,
    model: torch.nn.Module,
    config: dict[str, Any],
    epoch: int,
    step: int,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically; ``config`` must be plain data (it is stored as is)."""
    state = {
        "format": FORMAT,
        "meteornet_version": __version__,
        "config": _plain(config),
        "epoch": int(epoch),
        "step": int(step),
        "model": model.state_dict(),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "rng": rng_state(),
        "extra": _plain(extra or {}),
    }
    return atomic_torch_save(state, path)


def _check_archive(path: Path) -> None:
    """torch.load does not verify the CRC-32 its zip archive stores per record, so a flipped
    bit in the weights loads silently; check every record's CRC first (one read of the file)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except zipfile.BadZipFile:
        size = path.stat().st_size
        what = "it is empty" if size == 0 else f"its {size} bytes are not a zip archive: truncated, or another kind of file"
        raise ValueError(f"checkpoint {path} is not a PyTorch checkpoint ({what})") from None
    except (OSError, EOFError) as e:
        raise ValueError(f"checkpoint {path} is unreadable ({type(e).__name__}: {e})") from None
    except Exception as e:  # noqa: BLE001 - zlib / struct errors of a damaged archive
        raise ValueError(f"checkpoint {path} is corrupt ({type(e).__name__}: {e})") from None
    if bad is not None:
        raise ValueError(f"checkpoint {path} is corrupt: record {bad} fails its CRC-32 check (a damaged copy?)")


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            if k not in a:
                out.append(f"{prefix}{k}: missing in the checkpoint")
            elif k not in b:
                out.append(f"{prefix}{k}: {a[k]!r} in the checkpoint, missing here")
            else:
                out.extend(_diff(a[k], b[k], f"{prefix}{k}."))
        return out
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        a, b = list(a), list(b)
    return [] if a == b else [f"{prefix[:-1]}: {a!r} in the checkpoint, {b!r} here"]


def load_checkpoint(
    path: str | os.PathLike,
    *,
    model: torch.nn.Module | None = None,
    config: dict[str, Any] | None = None,
    compare: tuple[str, ...] | None = ("model",),
    map_location: str | torch.device = "cpu",
) -> dict[str, Any]:
    """Read a checkpoint (``weights_only=True``; ``pretrained:NAME``: a shipped network) and, if
    given, load it into ``model``.

    Raises ``FileNotFoundError`` / ``ValueError`` naming the file when it is missing,
    unreadable or not a meteornet checkpoint, and ``ValueError`` listing the differences
    when ``config`` disagrees with the stored one on the ``compare`` sections (default:
    the model's configuration; ``None`` compares everything) or the weights do not fit.
    """
    from ..utils.shipped import resolve_checkpoint

    path = Path(resolve_checkpoint(path))
    if path.is_dir():
        best = path / "best.pt"
        raise ValueError(f"checkpoint {path} is a folder; expected a .pt file" + (f" (e.g. {best})" if best.exists() else ""))
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    _check_archive(path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds on a damaged file
        if "weights_only" in str(e) or "Unsupported global" in str(e):
            raise ValueError(f"checkpoint {path} holds Python objects other than tensors and plain data, so it was not "
                             "written by meteornet; it is not loaded (that could run code from the file)") from None
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"checkpoint {path} cannot be read ({first})") from None
    if not isinstance(state, dict) or "model" not in state or "format" not in state:
        raise ValueError(f"{path} is a PyTorch file but not a meteornet checkpoint (it lacks the model weights and "
                         "run record that `meteornet train` / save_checkpoint write)")
    if state.get("format") != FORMAT:
        raise ValueError(f"checkpoint {path} was written by another meteornet version (checkpoint format "
                         f"{state.get('format')}, this version reads {FORMAT})")
    if config is not None:
        stored = state["config"]
        keys = sorted(set(stored) | set(config)) if compare is None else list(compare)
        diffs = [d for k in keys for d in _diff(stored.get(k), _plain(config.get(k)), f"{k}.")]
        if diffs:
            raise ValueError(f"checkpoint {path} was written for another configuration:\n  " + "\n  ".join(diffs))
    if model is not None:
        load_weights(model, state, path)
    return state


def load_weights(model: torch.nn.Module, state: dict[str, Any], path: str | os.PathLike = "checkpoint") -> None:
    """Load a checkpoint already read by :func:`load_checkpoint` into ``model``; raises
    ``ValueError`` naming ``path`` and the keys when the weights do not fit."""
    missing, unexpected = [], []
    own = model.state_dict()
    for k, v in state["model"].items():
        if k not in own:
            unexpected.append(k)
        elif own[k].shape != v.shape:
            unexpected.append(f"{k} (shape {tuple(v.shape)} in the checkpoint, {tuple(own[k].shape)} here)")
    missing = [k for k in own if k not in state["model"]]
    if missing or unexpected:
        raise ValueError(f"checkpoint {path} does not fit this model: missing {missing[:5]}, unexpected {unexpected[:5]}")
    model.load_state_dict(state["model"])
