"""A run folder's lock, its status, and the configuration changes a resume may make.

The lock is an OS advisory lock (``fcntl.flock`` on POSIX, ``msvcrt.locking`` on Windows) on
``<folder>/.lock``, held by the process that trains into the folder for the life of the run.
The operating system releases it when that process ends in any way, kill -9 included, so a
crashed run never blocks the next one; the file stays (removing it would race with the next
run taking it) and says which process held it last.
"""

from __future__ import annotations

import csv
import json
import os
import socket
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from ..config import RunConfig
from ..utils.paths import check_writable
from .build import has_split
from .checkpoint import load_checkpoint

LOCK_NAME = ".lock"
_WIN_OFFSET = 1 << 20  # Windows locks a byte range: one past the holder's record


class RunFolderBusy(RuntimeError):
    """Another live process holds the run folder's lock; ``str()`` names it."""


def _lock_fd(fd: int, shared: bool) -> bool:
    """Try to take the lock on ``fd`` without waiting; True when taken."""
    if os.name == "nt":  # pragma: no cover - exercised on Windows only
        import msvcrt

        os.lseek(fd, _WIN_OFFSET, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    import fcntl

    try:
        fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _unlock_fd(fd: int) -> None:
    if os.name == "nt":  # pragma: no cover
        import msvcrt

        os.lseek(fd, _WIN_OFFSET, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)
        return
    import fcntl

    fcntl.flock(fd, fcntl.LOCK_UN)


def _describe(record: dict[str, Any]) -> str:
    if not record:
        return "another process"
    host = record.get("host")
    where = f" on {host}" if host and host != socket.gethostname() else ""
    since = record.get("started")
    when = f", since {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(since))}" if isinstance(since, (int, float)) else ""
    return f"process {record.get('pid', '?')}{where} ({record.get('command', '?')}{when})"


def _read_record(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return {}


def _busy(folder: Path, who: str) -> RunFolderBusy:
    return RunFolderBusy(f"{folder} is in use by {who}: wait for that run to end, or choose another --out")


def holder(folder: str | os.PathLike) -> str | None:
    """Who holds ``folder``'s lock now (a description for messages), or None when no live
    process does. Writes nothing: a folder without a lock file is free."""
    path = Path(folder) / LOCK_NAME
    if not path.is_file():
        return None
    try:
        fd = os.open(path, os.O_RDONLY if os.name != "nt" else os.O_RDWR)
    except OSError:
        return None
    try:
        if _lock_fd(fd, shared=True):
            _unlock_fd(fd)
            return None
    finally:
        os.close(fd)
    return _describe(_read_record(path))


class RunLock:
    """``with RunLock(folder, "meteornet train"):`` holds the folder for the life of a run;
    raises :class:`RunFolderBusy` at once (never waits) when a live process holds it."""

    def __init__(self, folder: str | os.PathLike, command: str | None = None):
        self.folder = Path(folder)
        self.command = command or " ".join(["meteornet", *sys.argv[1:]])
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        if not _lock_fd(fd, shared=False):
            os.close(fd)
            raise _busy(self.folder, _describe(_read_record(path)))
        record = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command, "started": time.time()}
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(record).encode())
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                _unlock_fd(self._fd)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


# ----------------------------------------------------------------------------- resume changes

#: keys a resumed run may change: they decide how long it runs, where and how fast, and what is
#: logged, not what its weights are. Every other difference from the checkpoint is refused.
MAY_CHANGE_ON_RESUME = ("train.epochs", "train.max_steps", "train.num_workers", "train.checkpoint_every",
                        "train.threads", "train.device", "eval.batch_size", "log.", "out_dir", "name",
                        "data.root", "data.cache")


def _effective(cfg: dict[str, Any]) -> dict[str, Any]:
    """A configuration with every default filled in (keys added since a checkpoint was written
    take their defaults; the model's options its registered defaults), flattened to dotted keys."""
    from ..config import as_run_config
    from ..models.registry import model_defaults

    rc = as_run_config(cfg)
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


def config_changes(stored: dict[str, Any], now: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """``{dotted key: (checkpoint's value, this run's value)}`` for every key that differs,
    defaults filled in on both sides."""
    a, b = _effective(stored), _effective(now)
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
    return any(key == k or (k.endswith(".") and key.startswith(k)) for k in MAY_CHANGE_ON_RESUME)


def check_resume(path: Path, stored: dict[str, Any], now: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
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


# ----------------------------------------------------------------------------- status of run folders


def run_status(folder: str | os.PathLike) -> dict[str, Any] | None:
    """What a run folder holds, from its small files (config.yaml, history.csv, results.json and
    the lock; checkpoints are not read): None when ``folder`` is not a run folder."""
    import yaml

    folder = Path(folder)
    cfg_file = folder / "config.yaml"
    if not cfg_file.is_file():
        return None
    try:
        cfg = yaml.safe_load(cfg_file.read_text()) or {}
    except (OSError, yaml.YAMLError):
        cfg = {}
    rows: list[dict[str, str]] = []
    if (folder / "history.csv").is_file():
        try:
            with open(folder / "history.csv", newline="") as f:
                rows = list(csv.DictReader(f))
        except (OSError, csv.Error):
            rows = []
    from ..tasks import Classification, SceneFlow, Segmentation

    epochs = (cfg.get("train") or {}).get("epochs")
    task = cfg.get("task")
    kind = {c.name: c for c in (Classification, Segmentation, SceneFlow)}.get(task)
    main = f"val_{kind.main_metric}" if kind is not None else None
    vals = [float(r[main]) for r in rows if main and r.get(main) not in (None, "")]
    best = (max(vals) if kind.higher_is_better else min(vals)) if vals else None
    results = None
    if (folder / "results.json").is_file():
        try:
            results = json.loads((folder / "results.json").read_text())
        except (OSError, ValueError):
            results = None
    who = holder(folder)
    if who is not None:
        status = "running"
    elif results is not None and (epochs is None or len(rows) >= int(epochs) or results.get("epochs_done") == len(rows)):
        status = "finished"
    elif (folder / "last.pt").is_file():
        status = "interrupted"
    else:
        status = "not started"
    return {"folder": str(folder), "name": cfg.get("name"), "task": task, "model": (cfg.get("model") or {}).get("name"),
            "epochs_done": len(rows), "epochs": epochs, "best_metric": (main[4:] if main else None), "best": best,
            "status": status, "holder": who}


def find_runs(root: str | os.PathLike) -> list[dict[str, Any]]:
    """Every run folder at or below ``root`` (depth up to 3), by path."""
    root = Path(root)
    found = []
    for cfg in sorted({*root.glob("config.yaml"), *root.glob("*/config.yaml"), *root.glob("*/*/config.yaml"),
                       *root.glob("*/*/*/config.yaml")}):
        s = run_status(cfg.parent)
        if s is not None:
            found.append(s)
    return found


# ----------------------------------------------------------------------------- the steps of a run on its folder


def finished_results(folder: Path, state: dict, rc: RunConfig) -> dict[str, Any] | None:
    """The results of a run whose checkpoint has done every epoch and whose results.json (where
    the run writes one) is that checkpoint's; None when there is still something to do."""
    if state["epoch"] < rc.train.epochs or state["extra"]["step_in_epoch"] != 0:
        return None
    if not has_split(rc.data, rc.eval.split):
        return {"run": str(folder), "epochs_done": state["epoch"]}
    try:
        results = json.loads((folder / "results.json").read_text())
    except (OSError, ValueError):
        return None  # killed before results.json: the resume evaluates and writes it
    return results if results.get("epochs_done") == state["epoch"] else None


def file_stamp(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_mtime_ns, st.st_size


def read_resume(last: Path, config: dict, device: torch.device, world: int) -> tuple[dict, dict, tuple[int, int]]:
    """The checkpoint a resume continues from, the configuration changes it makes (all of
    them allowed: :func:`check_resume`) and the file's stamp; nothing is written."""
    stamp = file_stamp(last)
    state = load_checkpoint(last, map_location=device)
    changes = check_resume(last, state["config"], config)
    if state["extra"].get("world_size", 1) != world:
        raise ValueError(f"{last} was written by {state['extra'].get('world_size', 1)} process(es); resume it with as "
                         f"many (now {world})")
    return state, changes, stamp


def check_folder(folder: Path, resume: bool, locked: bool = False) -> None:
    """The run folder is free (no live run holds it; ``locked``: this process holds it) and
    holds a run exactly when resuming."""
    if not locked:
        check_writable(folder, "the run folder")
        who = holder(folder)
        if who is not None:
            raise _busy(folder, who)
    last = folder / "last.pt"
    if not resume and last.exists():
        raise FileExistsError(f"{folder} already holds a run (last.pt); pass --resume to continue it or choose another --out")
    if resume and not last.exists():
        raise FileNotFoundError(f"--resume: {last} does not exist (nothing to resume in {folder})")


def restore_best(last: Path, best_path: Path, best_epoch: int) -> None:
    """After a kill between last.pt and best.pt of the best epoch: best.pt is that epoch's
    state, which last.pt holds; copy it (atomically) unless best.pt already is it."""
    from ..utils.atomic import atomic_write

    if best_path.exists():
        try:
            if int(torch.load(best_path, map_location="cpu", weights_only=True)["epoch"]) == best_epoch:
                return
        except Exception:  # noqa: BLE001 - a damaged best.pt is rebuilt too
            pass
    data = last.read_bytes()
    atomic_write(best_path, lambda f: f.write(data))
