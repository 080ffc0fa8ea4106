"""A faster Triton interpreter for the kernel tests: the same semantics, less Python.

Triton's interpreter (3.x, ``triton.runtime.interpreter``) patches ``triton.language`` once per
grid run (``GridExecutor.__call__`` calls ``_patch_lang`` and restores the patches after the
run), and again for every call of a nested ``@triton.jit`` function (a helper such as
``_sqdist``, and every combine function of ``tl.max`` / ``tl.argmax`` / ``tl.sum``) through
``InterpretedFunction.__call__``. Each of those calls walks ``inspect.getmembers`` of four
modules and sets the same wrappers again: measured with cProfile on a ball query of 18 centres in
60 points, 40 % of the interpreter's time. :func:`install` keeps the first patching of a set of
language modules within one grid run and skips its repeats (they set what is already set), so
an interpreted kernel computes exactly what it computed before (the kernel tests check every
output against the naive references either way), 1.5-2.4x sooner.

Where Triton's internals differ (another version), :func:`install` changes nothing and returns False.
"""

from __future__ import annotations

import inspect


def install() -> bool:
    """Memoise the interpreter's ``_patch_lang`` within each grid run; False where this Triton
    has not the two functions it wraps."""
    try:
        import triton.language as tl
        from triton.runtime import interpreter
    except ImportError:
        return False
    patch_lang = getattr(interpreter, "_patch_lang", None)
    executor = getattr(interpreter, "GridExecutor", None)
    scope_type = getattr(interpreter, "_LangPatchScope", None)
    if getattr(patch_lang, "_memoised", False):  # installed already
        return True
    if patch_lang is None or executor is None or scope_type is None:
        return False
    run_grid = executor.__call__
    patched: set[frozenset[int]] = set()  # the language modules patched in the grid run under way

    def memoised(fn):
        key = frozenset(id(v) for v in fn.__globals__.values() if inspect.ismodule(v) and v in (tl, tl.core))
        if key in patched:
            return scope_type()  # nothing to restore: the grid run's own scope restores its patches
        scope = patch_lang(fn)
        patched.add(key)
        return scope

    def grid_call(self, *args, **kwargs):
        try:
            return run_grid(self, *args, **kwargs)
        finally:  # its scope restored the patches: the next run patches again
            patched.clear()

    memoised._memoised = True
    interpreter._patch_lang = memoised
    executor.__call__ = grid_call
    return True
