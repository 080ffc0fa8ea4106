"""The CPU ops on a busy machine: each op's time idle and while N busy-loop processes compete
for the cores, for meteornet's threading choices and for the peer libraries.

    python benchmarks/bench_contention.py [--busy N] [--repeats R] [--variants default,serial]
                                          [--compare-src DIR]

Every (variant, load) cell runs in a fresh child process (Numba's threading layer is fixed at
its first parallel launch, so variants cannot share a process); the children of one load level run one after another while the busy processes spin,
and the busy processes are stopped (and bounded by a deadline) by this script. Variants:

* ``default``: what the library does when the user sets nothing: Numba's ``tbb`` threading
  layer (``workqueue`` where oneTBB does not load), parallel kernels only above
  ``_backend.MIN_PARALLEL_WORK``;
* ``omp``: the same on Numba's ``omp`` layer (GNU OpenMP, the pool torch runs);
* ``workqueue``: the same on Numba's ``workqueue`` layer;
* ``always``: ``default`` with parallel kernels at every size;
* ``serial``: one thread (``torch.set_num_threads(1)``: the serial twins of the kernels);
* ``passive``: ``omp`` with ``OMP_WAIT_POLICY=PASSIVE`` in the environment;
* ``compare``: ``default`` of another checkout of meteornet (``--compare-src DIR``, e.g. a
  ``git worktree`` of an older commit), to compare two versions side by side in one run.

Prints one table: per op and implementation the median idle and loaded times, the slowdown
(loaded / idle) and, for meteornet rows, the ratio to the fastest peer idle and loaded.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time

VARIANTS = {
    "default": {},
    "omp": {"NUMBA_THREADING_LAYER": "omp"},
    "workqueue": {"NUMBA_THREADING_LAYER": "workqueue"},
    "always": {"METEORNET_BENCH_ALWAYS_PARALLEL": "1"},
    "serial": {"METEORNET_BENCH_THREADS": "1"},
    "passive": {"NUMBA_THREADING_LAYER": "omp", "OMP_WAIT_POLICY": "PASSIVE"},
    "compare": {},
}


def _busy(deadline: float) -> None:
    x = 0
    while time.time() < deadline:
        x += 1


def _child(variant: str, repeats: int, peers: bool) -> dict:
    import torch

    from meteornet import ops

    if os.environ.get("METEORNET_BENCH_THREADS"):
        torch.set_num_threads(int(os.environ["METEORNET_BENCH_THREADS"]))
    if os.environ.get("METEORNET_BENCH_ALWAYS_PARALLEL"):
        from meteornet.ops import _backend

        for k in _backend.MIN_PARALLEL_WORK:
            _backend.MIN_PARALLEL_WORK[k] = 0
    g = torch.Generator().manual_seed(0)
    big = torch.rand(1, 16384, 3, generator=g) * torch.tensor([1.0, 1.0, 0.2])
    small = torch.rand(1, 2048, 3, generator=g) * torch.tensor([1.0, 1.0, 0.2])
    centres = ops.gather(big, ops.farthest_point_sample(big, 2048))
    c32 = small[:, :32]
    batch = torch.rand(24, 512, 3, generator=g)  # MeteorNet-flow's first layer: B 8 x 3 frames
    bcentres = ops.gather(batch, ops.farthest_point_sample(batch, 256))
    r_big, r_small = 0.0458, 0.13
    cases = {
        "fps 24 x 512 -> 256": lambda: ops.farthest_point_sample(batch, 256),
        "ball query 24 x 256 x 512, k 32": lambda: ops.ball_query(bcentres, batch, 0.2, 32),
        "knn 24 x 512 -> 256, k 3": lambda: ops.knn(batch, bcentres, 3),
        "fps 16384 -> 2048": lambda: ops.farthest_point_sample(big, 2048),
        "fps 2048 -> 256": lambda: ops.farthest_point_sample(small, 256),
        "ball query 2048 x 16384, k 32": lambda: ops.ball_query(centres, big, r_big, 32),
        "ball query 32 x 2048, k 32": lambda: ops.ball_query(c32, small, r_small, 32),
        "knn 16384 -> 2048, k 3": lambda: ops.knn(big, centres, 3),
        "knn 32 -> 2048, k 8": lambda: ops.knn(c32, small, 8),
    }
    impl = {name: {"meteornet": fn} for name, fn in cases.items()}
    if peers:
        try:
            from pykdtree.kdtree import KDTree

            bn, cn, sn, c32n = big[0].numpy(), centres[0].numpy(), small[0].numpy(), c32[0].numpy()
            impl["ball query 2048 x 16384, k 32"]["pykdtree"] = lambda: KDTree(bn).query(cn, k=32, distance_upper_bound=r_big)
            impl["ball query 32 x 2048, k 32"]["pykdtree"] = lambda: KDTree(sn).query(c32n, k=32, distance_upper_bound=r_small)
            impl["knn 16384 -> 2048, k 3"]["pykdtree"] = lambda: KDTree(cn).query(bn, k=3)
            impl["knn 32 -> 2048, k 8"]["pykdtree"] = lambda: KDTree(sn).query(c32n, k=8)
        except ImportError:
            pass
        try:
            import fpsample

            bn, sn = big[0].numpy(), small[0].numpy()
            impl["fps 16384 -> 2048"]["fpsample"] = lambda: fpsample.bucket_fps_kdline_sampling(bn, 2048, h=5)
            impl["fps 2048 -> 256"]["fpsample"] = lambda: fpsample.bucket_fps_kdline_sampling(sn, 256, h=5)
        except ImportError:
            pass
    out: dict[str, dict[str, float]] = {}
    for name, fns in impl.items():
        for fn in fns.values():
            fn()  # compile / warm up
        times: dict[str, list[float]] = {k: [] for k in fns}
        for _ in range(repeats):  # round-robin within the op
            for k, fn in fns.items():
                t0 = time.perf_counter()
                fn()
                times[k].append(time.perf_counter() - t0)
        out[name] = {k: statistics.median(v) for k, v in times.items()}
    import numba

    import meteornet

    out["_info"] = {"threading_layer": str(numba.threading_layer()) if _launched() else "none",
                    "threads": torch.get_num_threads(), "module": os.path.dirname(meteornet.__file__)}
    return out


def _launched() -> bool:
    import numba

    try:
        numba.threading_layer()
        return True
    except ValueError:
        return False


def _run_child(variant: str, repeats: int, peers: bool, compare_src: str | None = None) -> dict:
    env = dict(os.environ, **VARIANTS[variant])
    if variant == "compare":
        env["PYTHONPATH"] = os.path.join(os.path.abspath(compare_src), "src") + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, __file__, "--child", variant, "--repeats", str(repeats)] + (["--peers"] if peers else [])
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if res.returncode != 0:
        raise RuntimeError(f"child {variant} failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--busy", type=int, default=os.cpu_count() or 2, help="busy-loop processes under load (default: cores)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--variants", default="default,omp,workqueue,always,serial")
    ap.add_argument("--compare-src", default=None, help="another meteornet checkout, run as variant 'compare'")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--peers", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child, args.repeats, args.peers)))
        return 0
    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; choose from {sorted(VARIANTS)}")
    if args.compare_src and "compare" not in variants:
        variants.append("compare")
    if "compare" in variants and not (args.compare_src and os.path.isdir(os.path.join(args.compare_src, "src", "meteornet"))):
        ap.error("variant 'compare' needs --compare-src DIR, a checkout holding src/meteornet")
    results: dict[str, dict[str, dict]] = {"idle": {}, "loaded": {}}
    for load in ("idle", "loaded"):
        procs = []
        if load == "loaded":
            deadline = time.time() + 1800
            procs = [mp.Process(target=_busy, args=(deadline,), daemon=True) for _ in range(args.busy)]
            for p in procs:
                p.start()
            time.sleep(0.5)
        try:
            for i, v in enumerate(variants):
                results[load][v] = _run_child(v, args.repeats, peers=(i == 0), compare_src=args.compare_src)
                print(f"{load}: {v} done ({results[load][v]['_info']})", file=sys.stderr, flush=True)
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                p.join()
    first = variants[0]
    print(f"{os.cpu_count()} cores, {args.busy} busy-loop processes under load; medians of {args.repeats} calls (ms)\n")
    print("| op | implementation | idle ms | loaded ms | slowdown | ratio to fastest peer idle | loaded |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for op in results["idle"][first]:
        if op.startswith("_"):
            continue
        peers = {k: (results["idle"][first][op][k], results["loaded"][first][op][k])
                 for k in results["idle"][first][op] if k != "meteornet"}
        best_idle = min((a for a, _ in peers.values()), default=None)
        best_load = min((b for _, b in peers.values()), default=None)
        for v in variants:
            a, b = results["idle"][v][op]["meteornet"], results["loaded"][v][op]["meteornet"]
            ri = f"{a / best_idle:.2f}" if best_idle else "-"
            rl = f"{b / best_load:.2f}" if best_load else "-"
            print(f"| {op} | meteornet {v} | {1e3 * a:.2f} | {1e3 * b:.2f} | {b / a:.2f} | {ri} | {rl} |")
        for k, (a, b) in peers.items():
            print(f"| {op} | {k} | {1e3 * a:.2f} | {1e3 * b:.2f} | {b / a:.2f} | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
