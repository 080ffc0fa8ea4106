"""Speed of the simulated LiDAR: sweeps per second of each sensor on a generated street, with
the rolling shutter (azimuth slices) and without, side by side in one run.

    python benchmarks/bench_lidar_sim.py [--sensors hdl64 vlp16 os128] [--slices 1 16] [--repeats 5]

A sweep is everything :func:`meteornet.data.generated.lidar_sim.sweep` does for one revolution: place the
moving actors at each slice's time, cast every ray (static geometry's index built once per
scene, the moving actors' per slice), noise, missing returns, labels and the three flows.
Rounds alternate the variants (round robin); medians are reported; the first round (which
builds the static index) is dropped.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sensors", nargs="+", default=["hdl64", "vlp16", "os128"])
    ap.add_argument("--slices", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    import os

    import trimesh

    from meteornet.data.generated.lidar_sim import engine, sensor, street, sweep

    scene = street(np.random.default_rng(0))
    faces = sum(len(a.faces) for a in scene.actors)
    moving = sum(a.moving for a in scene.actors)
    variants = {}
    for name in args.sensors:
        for k in args.slices:
            variants[f"{name}, {k} slice{'s' if k > 1 else ''}"] = (name, k)
    times = {v: [] for v in variants}
    points = {}
    for _ in range(args.repeats + 1):
        for v, (name, k) in variants.items():
            t0 = time.perf_counter()
            out = sweep(scene, sensor(name), 1, slices=k)
            times[v].append(time.perf_counter() - t0)
            points[v] = len(out["points"])
    print(f"street seed 0: {len(scene.actors)} actors ({moving} moving), {faces:,} triangles; ray engine {engine()}, "
          f"trimesh {trimesh.__version__}, {os.cpu_count()} CPUs; medians of {args.repeats} rounds (the first dropped)")
    print()
    print("| sweep | rays | returns | ms | sweeps/s |")
    print("|---|---|---|---|---|")
    for v, (name, _) in variants.items():
        s = sensor(name)
        med = statistics.median(times[v][1:])
        print(f"| {v} | {s.rings * s.columns:,} | {points[v]:,} | {med * 1e3:.0f} | {1 / med:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
