"""Atomic file writes: a temporary file beside the target, flushed and fsynced, renamed
over it, then the folder fsynced, so a killed process leaves either the old file or the
new one, never a half-written one."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], Any], durable: bool = True) -> Path:
    """Call ``write(f)`` on a binary temporary file beside ``path``, then rename it over
    ``path``. ``durable=False`` skips the fsyncs (still atomic; for caches that can be
    regenerated). The file gets the mode a plain ``open`` would give it (0666 less the
    umask), not the temporary file's private 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if not durable:
        return path
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text.encode()))


def atomic_savez(path: str | os.PathLike, durable: bool = True, **arrays: np.ndarray) -> Path:
    """``np.savez`` (uncompressed, no pickled objects needed to read it back) atomically."""
    return atomic_write(path, lambda f: np.savez(f, **arrays), durable)
