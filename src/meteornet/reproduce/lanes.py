"""The runs of a ``meteornet reproduce synthetic`` grid trained several at a time (``--lanes N``).

Each run (one label, one seed) is the same command restricted to it (``--runs LABEL --seeds K
--jobs 1``) in a process of its own with ``train.threads`` = the CPU count // N (and as many
OpenMP threads), its output in ``OUT/<task>/logs/<run>.log``. A row that scores another run's
network (``*_icpflows``) starts once that run has finished. The layers' small matrix products
do not keep several threads busy, so runs side by side use the cores better than one run with
all the threads (measured in docs/lidar_sim.md). An interrupted grid resumes as without lanes:
every run from its folder.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass
class Lane:
    name: str  # the run's folder name (label, or label_seedK)
    args: list[str]  # arguments of ``meteornet reproduce synthetic`` that run it alone
    after: str | None = None  # the run that must have finished first


def lane_threads(lanes: int) -> int:
    """Threads of each of ``lanes`` runs side by side on this machine (at least one)."""
    return max(1, (os.cpu_count() or 1) // lanes)


def train_in_lanes(jobs: list[Lane], lanes: int, logs: Path, poll: float = 1.0) -> list[str]:
    """Run ``jobs`` at most ``lanes`` at a time; returns the names of those that failed (or did
    not start because the run they wait for failed). Ctrl-C stops every running one."""
    if lanes < 1:
        raise ValueError(f"lanes must be >= 1, got {lanes}")
    names = [j.name for j in jobs]
    unknown = [j.after for j in jobs if j.after is not None and j.after not in names]
    if unknown:
        raise ValueError(f"runs wait for runs that are not in the list: {', '.join(unknown)}")
    logs.mkdir(parents=True, exist_ok=True)
    threads = lane_threads(lanes)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    pending, running, done, failed = list(jobs), {}, set(), []
    t0 = time.perf_counter()
    try:
        while pending or running:
            for name, (proc, log) in list(running.items()):
                if proc.poll() is None:
                    continue
                log.close()
                del running[name]
                ok = proc.returncode == 0
                (done.add(name) if ok else failed.append(name))
                print(f"== {name}: {'finished' if ok else f'FAILED (exit {proc.returncode})'} after "
                      f"{time.perf_counter() - t0:.0f} s; log {logs / (name + '.log')}", flush=True)
            for j in [j for j in pending if j.after in failed]:
                pending.remove(j)
                failed.append(j.name)
                print(f"== {j.name}: not started, {j.after} failed", flush=True)
            for j in [j for j in pending if j.after is None or j.after in done]:
                if len(running) >= lanes:
                    break
                pending.remove(j)
                log = open(logs / f"{j.name}.log", "a")
                cmd = [sys.executable, "-m", "meteornet", "reproduce", "synthetic", f"train.threads={threads}", *j.args]
                running[j.name] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), log)
                print(f"== {j.name}: started ({len(running)} of {lanes} lanes, {threads} thread(s) each)", flush=True)
            if running:
                time.sleep(poll)
    finally:
        for proc, log in running.values():  # interrupted: the runs resume from their folders next time
            proc.terminate()
            proc.wait()
            log.close()
    return failed
