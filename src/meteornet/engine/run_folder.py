"""The folder one run trains into, as one object (:class:`RunFolder`): its lock, every write
the run makes there, the checks before a run or a resume, and the configuration changes a
resume may make.

A run folder holds ``config.yaml`` (the resolved configuration), ``last.pt`` (written at every
epoch end and every ``train.checkpoint_every`` steps), ``best.pt`` (best validation
``task.main_metric``), ``history.csv`` (one row per epoch), ``results.json`` (test metrics at
the end), ``tb/`` (TensorBoard) when available, and ``.lock`` (:mod:`.run_lock`). Every file is
written atomically, and ``last.pt`` is the record: ``best.pt`` and ``history.csv`` follow it and
are rebuilt from it on resume when a kill came between the writes.

A run's steps on its folder: :meth:`RunFolder.check` (before anything is built) ->
:meth:`~RunFolder.read_resume` / :meth:`~RunFolder.finished` (a resume) -> :meth:`~RunFolder.open`
(the lock; config.yaml of a new run) -> :meth:`~RunFolder.save` and
:meth:`~RunFolder.write_history` at every epoch -> :meth:`~RunFolder.write_results` ->
:meth:`~RunFolder.close`. Nothing is written before ``open``: a refused run leaves no folder, a
refused resume leaves the folder as it was.
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from ..config import RunConfig, as_run_config, to_yaml
from ..models.registry import model_defaults
from ..utils.atomic import atomic_write, atomic_write_text
from ..utils.paths import check_writable
from .build import has_split
from .checkpoint import load_checkpoint, save_checkpoint
from .run_lock import RunFolderBusy, RunLock, busy, holder

__all__ = ["MAY_CHANGE_ON_RESUME", "RunFolder", "RunFolderBusy", "RunLock", "check_resume", "config_changes", "holder", "may_change"]


class RunFolder:
    """The folder of one run (``path``), seen from the process of rank ``rank``: only rank 0
    checks, locks and writes. ``csv``: whether history.csv is written (``log.csv``)."""

    def __init__(self, path: str | os.PathLike, rank: int = 0, *, csv: bool = True, command: str | None = None):
        self.path, self.rank, self.csv = Path(path), rank, csv
        self.last, self.best = self.path / "last.pt", self.path / "best.pt"
        self._lock = RunLock(self.path, command)
        self._stamp: tuple[int, int] | None = None  # last.pt as read_resume read it

    # -- before anything is built

    def check(self, resume: bool) -> None:
        """The folder is a folder, free (no live run holds it), writable, and holds a run exactly
        when resuming."""
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"the run folder {self.path} is a file; choose another --out (out_dir)")
        if self.rank == 0:
            self._check(resume, locked=False)

    def _check(self, resume: bool, locked: bool) -> None:
        if not locked:
            check_writable(self.path, "the run folder")
            who = holder(self.path)
            if who is not None:
                raise busy(self.path, who)
        if not resume and self.last.exists():
            raise FileExistsError(f"{self.path} already holds a run (last.pt); pass --resume to continue it or choose "
                                  "another --out")
        if resume and not self.last.exists():
            raise FileNotFoundError(f"--resume: {self.last} does not exist (nothing to resume in {self.path})")

    def read_resume(self, config: RunConfig, device: torch.device, world: int) -> tuple[dict, dict]:
        """The checkpoint a resume continues from and the configuration changes it makes (all of
        them allowed: :func:`check_resume`); nothing is written."""
        self._stamp = _stamp(self.last)
        state = load_checkpoint(self.last, map_location=device)
        changes = check_resume(self.last, state["config"], config)
        if state["extra"].get("world_size", 1) != world:
            raise ValueError(f"{self.last} was written by {state['extra'].get('world_size', 1)} process(es); resume it "
                             f"with as many (now {world})")
        return state, changes

    def finished(self, state: dict, rc: RunConfig) -> dict[str, Any] | None:
        """The results of a run whose checkpoint has done every epoch and whose results.json
        (where the run writes one) is that checkpoint's; None when there is still something to do."""
        if state["epoch"] < rc.train.epochs or state["extra"]["step_in_epoch"] != 0:
            return None
        if not has_split(rc.data, rc.eval.split):
            return {"run": str(self.path), "epochs_done": state["epoch"]}
        try:
            results = json.loads((self.path / "results.json").read_text())
        except (OSError, ValueError):
            return None  # killed before results.json: the resume evaluates and writes it
        return results if results.get("epochs_done") == state["epoch"] else None

    # -- the run's life

    def open(self, config: dict, rc: RunConfig, resume: bool, state: dict | None, changes: dict | None,
             device: torch.device, world: int) -> tuple[dict | None, dict | None]:
        """Take the lock (held until :meth:`close`; a second run, or a resume of a running one,
        stops here), check the folder again under it, and write a new run's config.yaml. A resume
        whose last.pt another run rewrote between the checks and the lock reads it again; returns
        the (state, changes) to resume from."""
        if self.rank != 0:
            return state, changes
        self._lock.acquire()
        self._check(resume, locked=True)
        if resume and _stamp(self.last) != self._stamp:
            state, changes = self.read_resume(rc, device, world)
        if not resume:
            self.write_config(config)
        return state, changes

    def write_config(self, config: dict) -> None:
        if self.rank == 0:
            atomic_write_text(self.path / "config.yaml", to_yaml(config))

    def save(self, path: Path, **checkpoint: Any) -> None:
        """``save_checkpoint(path, **checkpoint)`` (atomic) from rank 0."""
        if self.rank == 0:
            save_checkpoint(path, **checkpoint)

    def write_history(self, rows: list[dict]) -> None:
        """history.csv: one row per epoch (every key any row has)."""
        if self.rank != 0 or not self.csv or not rows:
            return
        keys: list[str] = []
        for r in rows:
            keys += [k for k in r if k not in keys]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(self.path / "history.csv", buf.getvalue())

    def restore_best(self, best_epoch: int) -> None:
        """After a kill between last.pt and best.pt of the best epoch: best.pt is that epoch's
        state, which last.pt holds; copy it (atomically) unless best.pt already is it."""
        if self.rank != 0:
            return
        if self.best.exists():
            try:
                if int(torch.load(self.best, map_location="cpu", weights_only=True)["epoch"]) == best_epoch:
                    return
            except Exception:  # noqa: BLE001 - a damaged best.pt is rebuilt too
                pass
        data = self.last.read_bytes()
        atomic_write(self.best, lambda f: f.write(data))

    def write_results(self, results: dict) -> None:
        if self.rank == 0:
            atomic_write_text(self.path / "results.json", json.dumps(results, indent=2, allow_nan=True))

    def close(self) -> None:
        """Release the lock (the OS does so too when the process ends in any way)."""
        self._lock.release()


def _stamp(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_mtime_ns, st.st_size


# ----------------------------------------------------------------------------- resume changes

#: keys a resumed run may change: they decide how long it runs, where and how fast, and what is
#: logged, not what its weights are. Every other difference from the checkpoint is refused.
MAY_CHANGE_ON_RESUME = ("train.epochs", "train.max_steps", "train.num_workers", "train.checkpoint_every",
                        "train.threads", "train.device", "eval.batch_size", "log.", "out_dir", "name",
                        "data.root", "data.cache")


def _effective(rc: RunConfig) -> dict[str, Any]:
    """A typed configuration with every default filled in (the model's options their registered
    defaults), flattened to dotted keys."""
    full = asdict(rc)
    name = full["model"].get("name")
    try:
        full["model"] = {"name": name, **model_defaults(name), **full["model"]}
    except (KeyError, ValueError):
        pass
    flat: dict[str, Any] = {}

    def walk(x: Any, prefix: str) -> None:
        if isinstance(x, dict) and x and prefix.count(".") < 2 and prefix not in ("data.params.", "data.augment."):
            for k, v in x.items():
                walk(v, f"{prefix}{k}.")
        else:
            flat[prefix[:-1]] = list(x) if isinstance(x, tuple) else x

    for k, v in full.items():
        walk(v, f"{k}.")
    return flat


def config_changes(stored: dict[str, Any], now: RunConfig) -> dict[str, tuple[Any, Any]]:
    """``{dotted key: (checkpoint's value, this run's value)}`` for every key that differs,
    defaults filled in on both sides: ``stored`` is the dict a checkpoint holds (typed here, at
    the disk boundary: keys added since it was written take their defaults), ``now`` the run's
    own :class:`RunConfig`."""
    a, b = _effective(as_run_config(stored)), _effective(now)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if _norm(a.get(k)) != _norm(b.get(k))}


def _norm(x: Any) -> Any:
    if isinstance(x, (list, tuple)):
        return [_norm(v) for v in x]
    if isinstance(x, dict):
        return {k: _norm(v) for k, v in x.items()}
    if isinstance(x, float) and x.is_integer():
        return int(x)
    return x


def may_change(key: str) -> bool:
    """Whether ``key`` (dotted) is one a resume, or a finished run read back, may differ in."""
    return any(key == k or (k.endswith(".") and key.startswith(k)) for k in MAY_CHANGE_ON_RESUME)


def check_resume(path: Path, stored: dict[str, Any], now: RunConfig) -> dict[str, tuple[Any, Any]]:
    """The changes a resume of ``path`` makes (all of them keys that may change), or
    ValueError listing, as ``key: old -> new``, those that would make the record lie about
    the weights."""
    changes = config_changes(stored, now)
    bad = {k: v for k, v in changes.items() if not may_change(k)}
    if bad:
        lines = "\n  ".join(f"{k}: {v[0]!r} -> {v[1]!r}" for k, v in bad.items())
        raise ValueError(f"--resume: {path} was trained with another configuration; a resumed run keeps it "
                         f"(only {', '.join(k.rstrip('.') + ('*' if k.endswith('.') else '') for k in MAY_CHANGE_ON_RESUME)} "
                         f"may change). Differences:\n  {lines}")
    return changes
