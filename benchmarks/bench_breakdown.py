"""Where the time of one MeteorNet-seg forward goes: matrix products, geometric ops, the rest.

    python benchmarks/bench_breakdown.py [--frames 2] [--batch 1] [--points 8192] [--chained-nsample 32]

For direct and chained-flow grouping (chained with the original's layer-1 nsample of 32*T and
with ``--chained-nsample``), in float32 and under bfloat16 autocast, one table row each:
median wall time of a forward; the time inside the matrix-product kernels (oneDNN linear,
mm, addmm; from torch.profiler, per forward); the time inside each geometric op (wall time
of the public ``meteornet.ops`` calls: FPS, neighbour search, IDW, gathers, chain_flow); and
what is left (activation, pooling, concatenation, Python). Against it: the MLP floor (the
nominal FLOPs of every linear layer at ``--gflops``, as bench_models.py counts them). This is
the evidence behind docs/benchmarks.md's statements about the speed goals (fp32 within 2x of
the floor, bf16 3x faster than fp32, chained within 1.3x of direct).
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_models import count_flops, scene  # noqa: E402

from meteornet import ops  # noqa: E402
from meteornet.models import create_model  # noqa: E402
from meteornet.utils import tune_malloc  # noqa: E402

GEOMETRIC = ("farthest_point_sample", "spatiotemporal_ball_query", "ball_query", "knn", "idw_interpolate", "gather",
             "chain_flow", "chain_flow_at")
GEMM = ("mkldnn::_linear_pointwise", "aten::mm", "aten::addmm", "aten::bmm")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--points", type=int, default=8192)
    ap.add_argument("--chained-nsample", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--gflops", type=float, default=360.0)
    ap.add_argument("--model", default="meteornet_seg_m")
    a = ap.parse_args(argv)
    tune_malloc()
    T, B = a.frames, a.batch
    gen = torch.Generator().manual_seed(0)
    pts, rgb, flow = scene(gen, B, T, a.points)
    radius = [0.98 + 0.01 * i for i in range(T)]
    acc: dict[str, float] = collections.defaultdict(float)
    originals = {name: getattr(ops, name) for name in GEOMETRIC}

    def timed(name, fn):
        def w(*args, **kw):
            t0 = time.perf_counter()
            r = fn(*args, **kw)
            acc[name] += time.perf_counter() - t0
            return r
        return w

    configs = [("direct", {}, {}), ("chained 32*T", {"grouping": "chained"}, {"backward_flow": flow}),
               (f"chained {a.chained_nsample}", {"grouping": "chained", "chained_nsample": a.chained_nsample},
                {"backward_flow": flow})]
    print(f"{a.model}, B={B}, T={T}, {a.points} points per frame, {torch.get_num_threads()} threads, "
          f"median of {a.repeats}; ms per forward")
    print("| grouping | dtype | wall ms | floor ms | wall / floor | matmul ms | geometric ms | of which FPS / search / IDW / gather / chain | rest ms |")
    print("|---|---|---:|---:|---:|---:|---:|---|---:|")
    for label, mkw, fkw in configs:
        model = create_model(a.model, num_frames=T, radius=radius, **mkw).eval()
        floor = count_flops(model, pts, rgb, **fkw) / (a.gflops * 1e9) * 1e3
        for dtype in ("fp32", "bf16"):
            ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if dtype == "bf16" else (lambda: torch.autocast("cpu", enabled=False))
            with torch.inference_mode(), ctx():
                for _ in range(3):
                    model(pts, rgb, **fkw)
                walls = []
                for _ in range(a.repeats):
                    t0 = time.perf_counter()
                    model(pts, rgb, **fkw)
                    walls.append(time.perf_counter() - t0)
                for name in GEOMETRIC:
                    setattr(ops, name, timed(name, originals[name]))
                acc.clear()
                n = 5
                with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
                    for _ in range(n):
                        model(pts, rgb, **fkw)
                for name in GEOMETRIC:
                    setattr(ops, name, originals[name])
            wall = statistics.median(walls) * 1e3
            mm = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in GEMM) / n / 1e3
            geo = {k: v / n * 1e3 for k, v in acc.items()}
            g = sum(geo.values())
            chain = geo.get("chain_flow", 0) + geo.get("chain_flow_at", 0)
            parts = " / ".join(f"{geo.get(k, 0):.1f}" for k in ("farthest_point_sample", "spatiotemporal_ball_query", "idw_interpolate", "gather"))
            parts += f" / {chain:.1f}"
            print(f"| {label} | {dtype} | {wall:.1f} | {floor:.1f} | {wall / floor:.2f} | {mm:.1f} | {g:.1f} | {parts} | {max(wall - mm - g, 0):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
