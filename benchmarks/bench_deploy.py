"""Deployment speed: one network's forward pass in PyTorch eager, ``torch.compile``
(Inductor), a ``torch.export`` program and ONNX Runtime, side by side in one run; plus a
training step eager vs compiled.

    python benchmarks/bench_deploy.py [--model meteornet_seg_m] [--frames 2] [--points 8192] [--repeats 11]
                                      [--skip-train] [--threads N] [--onnx-before]

The scene is ``bench_models.scene`` (a 40 m lidar-like slab with boxes, RGB features). The
variants are timed round-robin (one call of each in turn, ``--repeats`` rounds, after two
warm-up calls each), so the ratios compare like with like on a noisy machine; medians are
reported. The outputs of every variant are compared with eager (max abs difference), and
the ONNX file's size is printed. Compile and export times are one-off costs, shown apart. ``--onnx-before`` adds a second
ONNX file made with the dense searches (``meteornet.deploy.onnx_ops.translations(search="dense")``:
one centres x points block per ball query and kNN, as files were before the block search) to the
same round robin.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_models import scene  # noqa: E402

from meteornet.deploy import Deployable, export_onnx, export_program  # noqa: E402
from meteornet.models import create_model  # noqa: E402
from meteornet.utils import tune_malloc  # noqa: E402


def _round_robin(fns: dict, repeats: int) -> dict[str, float]:
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(2):
        for f in fns.values():
            f()
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="meteornet_seg_m")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--points", type=int, default=8192)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--threads", type=int, help="torch threads (default: as is)")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--onnx-before", action="store_true", help="also time the graph with the dense searches (translations(search='dense'))")
    args = ap.parse_args(argv)
    tune_malloc()
    if args.threads:
        torch.set_num_threads(args.threads)
    import onnxruntime as ort

    gen = torch.Generator().manual_seed(0)
    pts, rgb, _ = scene(gen, 1, args.frames, args.points)
    model = create_model(args.model, num_frames=args.frames).eval()
    inputs = {"points": pts, "features": rgb}
    if int(getattr(model, "in_channels", 0) or 0) == 0:
        inputs.pop("features")
    wrapped = Deployable(model)
    one_off: dict[str, float] = {}

    with torch.no_grad():
        ref = wrapped(**inputs)
        t0 = time.perf_counter()
        compiled = torch.compile(wrapped, fullgraph=True)
        compiled(**inputs)
        one_off["torch.compile (first call)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ep = export_program(model, inputs)
    program = ep.module()
    one_off["torch.export"] = time.perf_counter() - t0
    before = None
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        onnx_file = export_onnx(model, inputs, Path(d) / "net.onnx")
        one_off["ONNX export"] = time.perf_counter() - t0
        opts = ort.SessionOptions()
        if args.threads:
            opts.intra_op_num_threads = args.threads
        t0 = time.perf_counter()
        session = ort.InferenceSession(str(onnx_file.path), opts, providers=["CPUExecutionProvider"])
        one_off["ONNX Runtime session"] = time.perf_counter() - t0
        if args.onnx_before:
            from meteornet.deploy.onnx_ops import translations

            table = translations(search="dense")
            old = torch.onnx.export(ep, (), kwargs=inputs, dynamo=True, custom_translation_table=table, opset_version=18,
                                    verbose=False)
            old.save(str(Path(d) / "before.onnx"))
            before = ort.InferenceSession(str(Path(d) / "before.onnx"), opts, providers=["CPUExecutionProvider"])
    feed = {k: v.numpy() for k, v in inputs.items()}

    def eager():
        with torch.no_grad():
            return wrapped(**inputs)

    def comp():
        with torch.no_grad():
            return compiled(**inputs)

    def exported():
        with torch.no_grad():
            return program(**inputs)

    def onnx():
        return torch.from_numpy(session.run(None, feed)[0])

    fns = {"eager": eager, "torch.compile": comp, "torch.export": exported, "ONNX Runtime": onnx}
    if before is not None:
        fns["ONNX Runtime, dense searches (before)"] = lambda: torch.from_numpy(before.run(None, feed)[0])
    diffs = {k: float((f() - ref).abs().max()) for k, f in fns.items()}
    med = _round_robin(fns, args.repeats)
    print(f"{args.model}, {args.frames} frames x {args.points} points, batch 1, CPU, torch {torch.__version__}, "
          f"onnxruntime {ort.__version__}, {torch.get_num_threads()} torch threads; medians of {args.repeats} round-robin calls")
    print()
    print("| forward | ms | vs eager | max abs diff vs eager |")
    print("|---|---|---|---|")
    for k in fns:
        print(f"| {k} | {med[k] * 1e3:.1f} | {med['eager'] / med[k]:.2f}x | {diffs[k]:.1e} |")
    print()
    print(f"ONNX file: {onnx_file.size_bytes / 1e6:.1f} MB ({sum(p.numel() for p in model.parameters()):,} parameters)")
    print("one-off: " + ", ".join(f"{k} {v:.1f} s" for k, v in one_off.items()))
    if args.skip_train:
        return 0
    model.train()
    labels = torch.randint(0, 12, (1, args.frames, args.points), generator=gen)
    opt = torch.optim.SGD(model.parameters(), lr=0.0)  # lr 0: every step sees the same weights

    def train_step(net):
        def step():
            opt.zero_grad()
            out = net(pts, inputs.get("features")) if "features" in inputs else net(pts)
            loss = torch.nn.functional.cross_entropy(out.reshape(-1, out.shape[-1]), labels.reshape(-1))
            loss.backward()
            opt.step()
        return step

    t0 = time.perf_counter()
    ctrain = torch.compile(model, fullgraph=True)
    train_step(ctrain)()
    compile_train = time.perf_counter() - t0
    med = _round_robin({"eager": train_step(model), "torch.compile": train_step(ctrain)}, max(3, args.repeats // 2))
    print()
    print("| training step | ms | vs eager |")
    print("|---|---|---|")
    for k in ("eager", "torch.compile"):
        print(f"| {k} | {med[k] * 1e3:.1f} | {med['eager'] / med[k]:.2f}x |")
    print(f"one-off: torch.compile of the training step (first call) {compile_train:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
