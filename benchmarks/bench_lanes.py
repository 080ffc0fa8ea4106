"""Two trainings side by side with half the threads each (``reproduce synthetic --lanes 2``)
against the same two one after another with every thread (``--lanes 1``), in one run.

    python benchmarks/bench_lanes.py [--preset flow-synthetic-quick] [--steps 60] [--repeats 3]
                                     [overrides ...]

Each training is ``meteornet train --preset P train.max_steps=STEPS train.epochs=1`` (the
validation and test passes of that one epoch included, as in a grid) in a process of its own,
on the preset's data (generated once into a temporary cache before the rounds). Rounds
alternate the two ways; medians are reported, with the ratio lanes / one after another (below
1: the lanes are faster).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _train(preset: str, steps: int, threads: int, out: Path, cache: Path, extra: list[str]) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    cmd = [sys.executable, "-m", "meteornet", "train", "--preset", preset, "--out", str(out), "train.epochs=1",
           f"train.max_steps={steps}", f"train.threads={threads}", f"data.cache={cache}", "log.progress=never", *extra]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        _, err = p.communicate()
        if p.returncode:
            raise SystemExit(f"a training failed (exit {p.returncode}):\n{err[-2000:]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="flow-synthetic-quick")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("overrides", nargs="*", help="dotted overrides of both trainings (e.g. data.cache=DIR)")
    args = ap.parse_args(argv)
    cpus = os.cpu_count() or 1
    half = max(1, cpus // 2)
    times: dict[str, list[float]] = {"lanes": [], "serial": []}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        given = next((o.split("=", 1)[1] for o in args.overrides if o.startswith("data.cache=")), None)
        cache = Path(given) if given else root / "cache"
        extra = [o for o in args.overrides if not o.startswith("data.cache=")]
        _wait([_train(args.preset, 1, cpus, root / "warm", cache, extra)])  # the data, made once
        for r in range(args.repeats):
            for way in (("lanes", "serial") if r % 2 == 0 else ("serial", "lanes")):
                t0 = time.perf_counter()
                if way == "lanes":
                    _wait([_train(args.preset, args.steps, half, root / f"{way}{r}-{k}", cache, extra) for k in range(2)])
                else:
                    for k in range(2):
                        _wait([_train(args.preset, args.steps, cpus, root / f"{way}{r}-{k}", cache, extra)])
                times[way].append(time.perf_counter() - t0)
    lanes, serial = statistics.median(times["lanes"]), statistics.median(times["serial"])
    print(f"Two trainings of `{args.preset}` ({args.steps} steps and one validation and test pass each), "
          f"{cpus} CPUs, medians of {args.repeats}:\n")
    print("| way | threads each | wall s (median) | all rounds s |\n|---|---|---|---|")
    print(f"| side by side (--lanes 2) | {half} | {lanes:.1f} | {' '.join(f'{t:.1f}' for t in times['lanes'])} |")
    print(f"| one after another (--lanes 1) | {cpus} | {serial:.1f} | {' '.join(f'{t:.1f}' for t in times['serial'])} |")
    print(f"\nratio lanes / one after another: {lanes / serial:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
