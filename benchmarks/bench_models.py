"""MeteorNet-seg inference speed: the paper's runtime analysis (supplementary, "Model Run
Time Analysis") on this machine, beside the time the MLP arithmetic alone would take.

    python benchmarks/bench_models.py [--quick] [--model meteornet_seg_m] [--gflops 360] [--device cuda]

A grid over batch size {1, 2, 4} and frames {1, 2, 3, 4}, direct and chained-flow
grouping, 8192 points per frame, in sequences per second (median of the timed calls; the
variants of a cell are timed round-robin, so the "vs direct" ratio compares like with like).
Beside each cell: the floor, i.e. the nominal FLOPs of every linear layer (counted with
forward hooks, every MLP row computed as the layer table writes it; the network itself
evaluates some first layers by parts, with fewer FLOPs) divided by the machine's GEMM rate (``--gflops``; default
360 GFLOP/s fp32, the rate measured on the 2-core development machine), and the ratio time / floor. Chained
grouping includes ``ops.chain_flow`` of the input flows on the fly.

The scene: per frame, 8192 points of a 40 m x 40 m lidar-like slab (ground with noise,
plus 20 boxes of random size) that moves 0.3 m per frame, RGB features; backward flows
are the true motion plus noise.

``--device cuda`` runs the same grid on a GPU (timed with ``torch.cuda.synchronize``; bf16
autocast on the GPU), the comparison the paper's GTX 1080 Ti figures invite; give that
GPU's own GEMM rate as ``--gflops`` for a meaningful floor.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from meteornet.models import create_model
from meteornet.utils import tune_malloc


def scene(gen: torch.Generator, B: int, T: int, N: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    n_ground = N // 2
    frames = []
    for _ in range(B):
        centres = torch.rand(20, 3, generator=gen) * torch.tensor([40.0, 40.0, 0.0])
        sizes = 0.5 + 3 * torch.rand(20, 3, generator=gen)
        seq = []
        for t in range(T):
            ground = torch.rand(n_ground, 3, generator=gen) * torch.tensor([40.0, 40.0, 0.1])
            which = torch.randint(0, 20, (N - n_ground,), generator=gen)
            boxes = centres[which] + (torch.rand(N - n_ground, 3, generator=gen) - 0.5) * sizes[which]
            boxes[:, 2] = boxes[:, 2].abs()
            seq.append(torch.cat([ground, boxes]) + torch.tensor([0.3 * t, 0.0, 0.0]))
        frames.append(torch.stack(seq))
    pts = torch.stack(frames)  # (B, T, N, 3)
    rgb = torch.rand(B, T, N, 3, generator=gen)
    flow = torch.tensor([-0.3, 0.0, 0.0]) + 0.02 * torch.randn(B, T, N, 3, generator=gen)
    return pts, rgb, flow


def count_flops(model: torch.nn.Module, *args, **kwargs) -> float:
    total = 0.0

    def hook(mod, inp, _out):
        nonlocal total
        total += 2.0 * inp[0].numel() * mod.out_features  # rows x in x out multiply-adds

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, torch.nn.Linear)]
    was_training = model.training
    model.train()  # the eval path calls the folded weights directly, past the module hooks
    split = [m for m in model.modules() if getattr(m, "split_first", False)]
    for m in split:  # nominal FLOPs of the architecture: every MLP row computed as written
        m.split_first = False
    with torch.no_grad():
        model(*args, **kwargs)
    for m in split:
        m.split_first = True
    model.train(was_training)
    for h in handles:
        h.remove()
    return total


def time_interleaved(fns, repeats: int, min_seconds: float) -> list[float]:
    """Median seconds of each function, timed round-robin (one call of each per round), so a
    drift of the machine's speed affects all of them alike and their ratios stay fair."""
    for fn in fns:
        fn()
    ts: list[list[float]] = [[] for _ in fns]
    t_end = time.perf_counter() + min_seconds * len(fns)
    while len(ts[0]) < repeats or time.perf_counter() < t_end:
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            ts[i].append(time.perf_counter() - t0)
        if len(ts[0]) >= 50:
            break
    return [statistics.median(t) for t in ts]


#: the paper's supplementary runtime table (GTX 1080 Ti, batch 1, 8192 points per frame)
PAPER_SEQ_PER_S = {
    ("meteornet_seg_m", "direct", 1, 2): 8.0, ("meteornet_seg_m", "chained", 1, 2): 4.1,
    ("meteornet_seg_m", "direct", 1, 4): 4.3, ("meteornet_seg_m", "chained", 1, 4): 2.8,
}


def profile_train_step(model, pts, rgb, kw, device) -> tuple[float, float | None]:
    """One forward + backward (cross-entropy to random labels) after a warm-up step, under
    torch.profiler: its wall time in ms and, on CUDA, the share of it the GPU spent in
    kernels (a share near 1: GPU-bound; far below: launch- or host-bound)."""
    from torch.profiler import ProfilerActivity, profile

    model.train()

    def step():
        out = model(pts, rgb, **kw)
        loss = torch.nn.functional.cross_entropy(out.flatten(0, -2), torch.zeros(out[..., 0].numel(), dtype=torch.long,
                                                                                  device=out.device))
        loss.backward()
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    step()
    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
    with profile(activities=acts) as prof:
        t0 = time.perf_counter()
        step()
        wall = time.perf_counter() - t0
    model.eval()
    model.zero_grad(set_to_none=True)
    if device.type != "cuda":
        return wall * 1e3, None
    busy_us = sum(e.device_time for e in prof.events() if e.device_type.name == "CUDA")  # kernel time, microseconds
    return wall * 1e3, busy_us / (wall * 1e6)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="meteornet_seg_m")
    ap.add_argument("--points", type=int, default=8192, help="points per frame")
    ap.add_argument("--batches", default="1,2,4")
    ap.add_argument("--frames", default="1,2,3,4")
    ap.add_argument("--gflops", type=float, default=360.0, help="measured fp32 GEMM rate of this machine")
    ap.add_argument("--bf16", action="store_true", help="also time autocast bfloat16 and report its output change")
    ap.add_argument("--quick", action="store_true", help="batch 1, frames 1 and 2 only")
    ap.add_argument("--chained-nsample", type=int, help="also time chained grouping with this layer-1 nsample "
                    "(the original's is 32*T; 32 is direct grouping's)")
    ap.add_argument("--default-malloc", action="store_true", help="do not call meteornet.utils.tune_malloc()")
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda[:i]")
    ap.add_argument("--npoints", default=None, help="centres per set-abstraction layer, e.g. 32,16,8,4 (tiny runs)")
    ap.add_argument("--profile-train", action="store_true",
                    help="also profile one training step per cell (CUDA): the share of its wall time in GPU kernels")
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: torch.cuda.is_available() is False on this machine")
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    tuned = False if args.default_malloc else tune_malloc()
    batches = [1] if args.quick else [int(b) for b in args.batches.split(",")]
    frames = [1, 2] if args.quick else [int(t) for t in args.frames.split(",")]
    gen = torch.Generator().manual_seed(0)
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"{torch.get_num_threads()} threads"
    print(f"{args.model}, {args.points} points per frame, torch {torch.__version__}, {where}, malloc tuned: {tuned}")
    head = "| grouping | B | T | seq/s | ms / batch | vs direct | MLP GFLOP | fp32 floor ms | time / floor | paper 1080 Ti seq/s | x paper |"
    if args.bf16:
        head += " bf16 seq/s | bf16 speed-up | bf16 max abs logit change |"
    if args.profile_train:
        head += " train step ms | share in GPU kernels |"
    variants = [("direct", {}), ("chained", {})]
    if args.chained_nsample:
        variants.append((f"chained, nsample {args.chained_nsample}", {"chained_nsample": args.chained_nsample}))
    rows: dict[str, list[str]] = {label: [] for label, _ in variants}
    for T in frames:
        radius = tuple(0.98 + 0.01 * i for i in range(max(T, 3)))
        sizes = {"npoints": [int(v) for v in args.npoints.split(",")]} if args.npoints else {}
        models = [create_model(args.model, num_frames=T, radius=radius,
                               grouping="chained" if label.startswith("chained") else "direct", **sizes, **extra).eval().to(device)
                  for label, extra in variants]
        for B in batches:
            pts, rgb, flow = (x.to(device) for x in scene(gen, B, T, args.points))
            runs, kws = [], []
            for model in models:
                kw = {"backward_flow": flow} if model.grouping == "chained" else {}

                def run(model=model, kw=kw):
                    with torch.no_grad():
                        out = model(pts, rgb, **kw)
                    sync()
                    return out

                runs.append(run)
                kws.append(kw)
            # every variant of this cell timed round-robin: the ratios compare like with like
            secs = time_interleaved(runs, 3, 1.0)
            if args.bf16:

                def bf16(run):
                    def run16():
                        with torch.autocast(device.type, dtype=torch.bfloat16):
                            return run()
                    return run16

                runs16 = [bf16(r) for r in runs]
                secs16 = time_interleaved(runs16, 3, 1.0)
            for i, ((label, _), model) in enumerate(zip(variants, models)):
                sec = secs[i]
                flops = count_flops(model, pts, rgb, **kws[i])
                floor = flops / (args.gflops * 1e9)
                paper = PAPER_SEQ_PER_S.get((args.model, label, B, T)) if args.points == 8192 else None
                row = (f"| {label} | {B} | {T} | {B / sec:.2f} | {sec * 1e3:.0f} | {sec / secs[0]:.2f} | {flops / 1e9:.2f} | "
                       f"{floor * 1e3:.1f} | {sec / floor:.1f} | {paper or '-'} | "
                       f"{f'{B / sec / paper:.1f}' if paper else '-'} |")
                if args.bf16:
                    change = (runs16[i]().float() - runs[i]()).abs().max().item()
                    row += f" {B / secs16[i]:.2f} | {sec / secs16[i]:.2f} | {change:.3f} |"
                if args.profile_train:
                    step_ms, share = profile_train_step(model, pts, rgb, kws[i], device)
                    row += f" {step_ms:.1f} | {'-' if share is None else f'{100 * share:.0f} %'} |"
                rows[label].append(row)
            print(f"  timed B={B} T={T}", file=sys.stderr, flush=True)
    print(head)
    print("|" + "|".join(["---"] * (head.count("|") - 1)) + "|")
    for label, _ in variants:
        for row in rows[label]:
            print(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
