"""A run folder's lock: an OS advisory lock (``fcntl.flock`` on POSIX, ``msvcrt.locking`` on
Windows) on ``<folder>/.lock``, held by the process that trains into the folder for the life of
the run. The operating system releases it when that process ends in any way, kill -9 included,
so a crashed run never blocks the next one; the file stays (removing it would race with the
next run taking it) and says which process held it last.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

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


def busy(folder: Path, who: str) -> RunFolderBusy:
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
            raise busy(self.folder, _describe(_read_record(path)))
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
