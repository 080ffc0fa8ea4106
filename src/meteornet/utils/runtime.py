"""Process-level runtime tuning (opt-in; the CLI and the benchmarks call it)."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_done = False


def tune_malloc(mmap_threshold: int = 1 << 30, trim_threshold: int = 1 << 32) -> bool:
    """Keep large activations on the heap instead of a fresh ``mmap`` per tensor.

    glibc serves every allocation above its mmap threshold (at most 32 MiB by default) with
    a new mapping, and each call then page-faults the whole buffer again: a (65536 x 128)
    float32 layer output is exactly 32 MiB. Raising the threshold (and the trim threshold,
    so freed memory is not returned to the OS at once) made MeteorNet-seg-m inference 1.25x
    faster on this machine (``benchmarks/bench_models.py``). Equivalent to the environment
    variables ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_``. It changes the whole
    process, so a library never does it on import; returns False where glibc is absent.
    """
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, ctypes.c_int(min(mmap_threshold, 2**31 - 1))) == 1
        ok &= libc.mallopt(_M_TRIM_THRESHOLD, ctypes.c_int(min(trim_threshold, 2**31 - 1))) == 1
    except (OSError, AttributeError):
        return False
    _done = ok
    return ok
