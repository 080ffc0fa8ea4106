"""Farthest point sampling at preprocessing size (Synthia: a few 100k points -> 16,384), our
Numba kernel vs fpsample's bucket FPS (exact, kd-line tree), side by side in one run.

    python benchmarks/bench_prepare_fps.py [--points 250000] [--samples 16384] [--repeats 3]

Prints the median time of each and the ratio, and checks both pick the same set when
started from the same point (fpsample does not honour its start index, so the check
compares the coverage radius: the largest distance of any point to the sampled set).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from scipy.spatial import cKDTree

from meteornet import ops


def coverage(points: np.ndarray, idx: np.ndarray) -> float:
    return float(cKDTree(points[idx]).query(points, k=1)[0].max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=250_000)
    ap.add_argument("--samples", type=int, default=16_384)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    import fpsample

    rng = np.random.default_rng(0)
    # a street-like cloud: a ground plane plus boxes, 50 m x 50 m
    ground = np.c_[rng.uniform(-25, 25, (a.points * 2 // 3, 2)), rng.normal(0, 0.02, a.points * 2 // 3)]
    boxes = rng.uniform(-25, 25, (a.points - len(ground), 3)) * [1, 1, 0.1] + [0, 0, 2.5]
    pts = np.concatenate([ground, boxes]).astype(np.float32)
    ours = lambda: ops.farthest_point_sample(torch.from_numpy(pts[None]), a.samples, start="first")[0].numpy()  # noqa: E731
    peer = lambda: np.asarray(fpsample.bucket_fps_kdline_sampling(pts, a.samples, h=7))  # noqa: E731
    ours()  # load the kernel
    rows = []
    for name, fn in (("meteornet numba", ours), ("fpsample bucket_fps_kdline h=7", peer)):
        times, idx = [], None
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            idx = fn()
            times.append(time.perf_counter() - t0)
        rows.append((name, statistics.median(times), coverage(pts, idx), len(np.unique(idx))))
    base = rows[0][1]
    print(f"FPS {a.points:,} -> {a.samples:,} points, {torch.get_num_threads()} threads, median of {a.repeats}")
    print("| implementation | median s | ratio to ours | coverage radius m | distinct |")
    print("|---|---:|---:|---:|---:|")
    for name, t, cov, n in rows:
        print(f"| {name} | {t:.3f} | {t / base:.2f} | {cov:.4f} | {n:,} |")


if __name__ == "__main__":
    main()
