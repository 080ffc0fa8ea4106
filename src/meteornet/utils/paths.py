"""Checks of a path a user gave, with a message that says what it is and what was expected."""

from __future__ import annotations

import os
from pathlib import Path


def _need(path: str | os.PathLike, what: str, folder: bool) -> Path:
    p = Path(path)
    found, wanted = ("file", "folder") if folder else ("folder", "file")
    if (p.is_file() if folder else p.is_dir()):
        raise ValueError(f"{what} {p} is a {found}; expected a {wanted}")
    if not (p.is_dir() if folder else p.is_file()):
        raise FileNotFoundError(f"{what} {p} does not exist")
    return p


def need_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` must be an existing file: FileNotFoundError when nothing is there,
    ValueError when it is a folder."""
    return _need(path, what, folder=False)


def need_dir(path: str | os.PathLike, what: str) -> Path:
    """``path`` must be an existing folder: FileNotFoundError when nothing is there,
    ValueError when it is a file."""
    return _need(path, what, folder=True)


def output_file(path: str | os.PathLike, what: str, suffixes: tuple[str, ...] | None = None) -> Path:
    """``path`` is where a file will be written: not a folder, its folder must exist (or be
    creatable), and with one of ``suffixes`` when given."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} {p} is a folder; give a file name in it (e.g. {p / ('out' + (suffixes or ('',))[0])})")
    if suffixes and p.suffix.lower() not in suffixes:
        raise ValueError(f"{what} {p} must end in {' or '.join(suffixes)}, got {p.suffix or 'no suffix'!r}")
    if p.parent.exists() and not p.parent.is_dir():
        raise ValueError(f"{what} {p}: {p.parent} is a file, not a folder")
    check_writable(p.parent, f"{what} {p}")
    return p


def check_writable(folder: str | os.PathLike, what: str) -> None:
    """ValueError naming ``what`` when nothing can be written in ``folder`` (or, where it does
    not exist yet, in the nearest folder above it that does): tried with a temporary file,
    removed at once, because permissions alone do not tell (root, read-only mounts, /sys)."""
    import tempfile

    here = Path(folder) if str(folder) else Path(".")
    while not here.exists() and here != here.parent:
        here = here.parent
    if not here.is_dir():
        raise ValueError(f"{what}: {here} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=here):
            pass
    except OSError as e:
        raise ValueError(f"{what}: cannot write in {here} ({e.strerror or e})") from None
