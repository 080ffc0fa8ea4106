"""Running the jobs of ``meteornet data prepare``, and checks shared by the datasets' ``check``.

:func:`run_jobs` runs one job per output file in a process pool, with a progress bar; an output
that exists is skipped (so an interrupted run resumes), every output is written atomically by
its job (a temporary file renamed into place: a kill never leaves a half-written file), and
the :class:`Summary` lists what was written, skipped and why, and what failed and why.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Summary:
    written: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)

    def report(self) -> str:
        lines = [f"{len(self.written)} written, {len(self.skipped)} skipped, {len(self.failed)} failed"]
        for name, why in self.skipped[:20]:
            lines.append(f"  skipped {name}: {why}")
        if len(self.skipped) > 20:
            lines.append(f"  ... and {len(self.skipped) - 20} more skipped")
        for name, why in self.failed:
            lines.append(f"  FAILED {name}: {why}")
        return "\n".join(lines)


def _ignore_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_job(job: tuple[Callable, tuple]) -> str | None:
    fn, args = job
    try:
        fn(*args)
        return None
    except Exception as e:  # noqa: BLE001 - reported per file in the summary
        return f"{type(e).__name__}: {e}"


def run_jobs(jobs: list[tuple[str, Path, Callable, tuple]], workers: int | None = None, progress: bool | None = None) -> Summary:
    """jobs: ``(name, output path, function, args)``; an existing output is skipped."""
    summary = Summary()
    todo = []
    for name, out, fn, args in jobs:
        if out.exists():
            summary.skipped.append((name, f"{out.name} exists"))
        else:
            todo.append((name, out, fn, args))
    if progress is None:
        progress = sys.stderr.isatty()
    workers = workers if workers is not None else min(len(todo), os.cpu_count() or 1)
    bar = None
    if progress and todo:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc="prepare", dynamic_ncols=True)
    if workers <= 1 or len(todo) <= 1:
        results = map(_run_job, [(fn, args) for _, _, fn, args in todo])
        pairs = zip(todo, results)
        for (name, _, _, _), err in pairs:
            (summary.failed.append((name, err)) if err else summary.written.append(name))
            if bar is not None:
                bar.update(1)
    else:
        # the workers ignore Ctrl-C: the main process takes it, cancels the jobs not started and
        # lets the running ones finish their atomic writes (no worker prints a traceback)
        pool = ProcessPoolExecutor(workers, initializer=_ignore_sigint)
        try:
            for (name, _, _, _), err in zip(todo, pool.map(_run_job, [(fn, args) for _, _, fn, args in todo])):
                (summary.failed.append((name, err)) if err else summary.written.append(name))
                if bar is not None:
                    bar.update(1)
        except KeyboardInterrupt:
            pool.shutdown(wait=True, cancel_futures=True)
            if bar is not None:
                bar.close()
            raise
        pool.shutdown()
    if bar is not None:
        bar.close()
    return summary


def check_flow_dataset(ds) -> list[str]:
    """Problems of every file of a scene-flow dataset object (``files``, ``read(i)``)."""
    problems = []
    for i, f in enumerate(ds.files):
        try:
            frames, flow, mask, *_ = ds.read(i)
        except (ValueError, OSError) as e:
            problems.append(str(e) if str(e).startswith(str(f)) else f"{f}: {e}")
            continue
        if not np.asarray(mask).any():
            problems.append(f"{f}: no valid reference point (mask all False)")
    return problems
