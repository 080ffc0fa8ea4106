"""The choices inside the ONNX graph, each timed side by side in ONNX Runtime (call by call,
alternating), on the benchmark scene of ``bench_models.py`` (MeteorNet-seg-m's inputs):

* ``fps``: farthest point sampling (2,048 picks) by the whole-cloud loop, by the block loop where
  the graph's threshold sends it, and by the block loop always; the kernel beside;
* ``runs``: the first ball query and the last 3-NN of MeteorNet-seg-m, alone, with the blocks in one
  run padded to the fullest, in three equal runs and in the shipped runs (``GROUP_ENDS``);
* ``rewriter``: the network exported with and without onnxscript's pattern rewriter (the same
  outputs; ``export_onnx`` leaves it out).

    python benchmarks/bench_onnx_parts.py [--parts fps runs rewriter] [--points 8192 16384] [--repeats 5]

``--points``: points per frame (2 frames). Every graph's results are checked equal to the op's or
the other file's before timing.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_models import scene  # noqa: E402
from profile_onnx import _median as _times, _op_in_onnx, _ort_session as _session, _Record  # noqa: E402

from meteornet import ops  # noqa: E402
from meteornet.models import create_model  # noqa: E402


def _row(label: str, ms: dict[str, float], base: str) -> str:
    return f"| {label} | " + " | ".join(f"{v:.1f} ({v / ms[base]:.2f})" for v in ms.values()) + " |"


class _FPS(torch.nn.Module):
    def forward(self, x):
        return ops.farthest_point_sample(x, 2048)


def fps_table(points: list[int], repeats: int) -> None:
    import meteornet.deploy.onnx_fps as F
    from meteornet.deploy.onnx_ops import translations

    d, sess = Path(tempfile.mkdtemp()), {}
    shipped = F.FPS_BLOCKS_FROM
    for name, frm in (("whole-cloud loop", 10**12), (f"the graph (blocks from {shipped:,})", shipped),
                      ("block loop always", 1)):
        F.FPS_BLOCKS_FROM = frm
        dyn = torch.export.Dim.AUTO
        prog = torch.onnx.export(_FPS().eval(), (torch.rand(1, 3000, 3),), dynamo=True, custom_translation_table=translations(),
                                 opset_version=18, input_names=["x"], dynamic_shapes=({0: dyn, 1: dyn},), verbose=False)
        prog.save(str(d / f"fps{len(sess)}.onnx"))
        sess[name] = _session(d / f"fps{len(sess)}.onnx")
    F.FPS_BLOCKS_FROM = shipped
    print("\n### FPS, 2,048 picks: ms (x the whole-cloud loop's time)\n")
    print("| points | kernel | " + " | ".join(sess) + " |\n|---|---|" + "---|" * len(sess))
    for n in points:
        pts, _, _ = scene(torch.Generator().manual_seed(0), 1, 2, n)
        x = pts.reshape(1, -1, 3).contiguous()
        want = ops.farthest_point_sample(x, 2048).numpy()
        for k, s in sess.items():
            if not np.array_equal(s.run(None, {"x": x.numpy()})[0], want):
                raise SystemExit(f"FPS by {k} differs from the kernel at {x.shape[1]} points")
        fns = {"kernel": lambda: ops.farthest_point_sample(x, 2048)}
        fns |= {k: (lambda s=s: s.run(None, {"x": x.numpy()})) for k, s in sess.items()}
        ms = _times(fns, repeats)
        print(_row(f"{x.shape[1]:,}", ms, "whole-cloud loop"))


def runs_table(points: list[int], repeats: int) -> None:
    import meteornet.deploy.onnx_blocks as S

    shipped = S.GROUP_ENDS
    variants = {"one run": (20,), "three equal runs": (7, 14, 20), f"shipped {shipped}": shipped}
    print("\n### The searches' runs of blocks: ms (x one run's time)\n")
    print("| op call | " + " | ".join(variants) + " |\n|---|" + "---|" * len(variants))
    for n in points:
        pts, rgb, _ = scene(torch.Generator().manual_seed(0), 1, 2, n)
        model = create_model("meteornet_seg_m", num_frames=2).eval()
        rec = _Record()
        with torch.no_grad(), rec:
            model(points=pts, features=rgb)
        calls = [c for c in rec.calls if c[0]._schema.name.endswith(("ball_query", "knn"))]
        for func, a, kw in (calls[0], calls[-1]):  # the first ball query, the last propagation's 3-NN
            d, sess = Path(tempfile.mkdtemp()), {}
            for name, ends in variants.items():
                S.GROUP_ENDS = ends
                sess[name] = _op_in_onnx(func, a, kw, d, len(sess))
            S.GROUP_ENDS = shipped
            want = func(*a, **kw)
            for name, (s, feed) in sess.items():
                if not all(np.array_equal(g, w.numpy()) for g, w in zip(s.run(None, feed), want)):
                    raise SystemExit(f"{func} with {name} differs from the op")
            ms = _times({k: (lambda s=s, f=f: s.run(None, f)) for k, (s, f) in sess.items()}, repeats)
            shapes = " ".join("x".join(map(str, t.shape)) for t in a[:2])
            print(_row(f"{func._schema.name.split('::')[-1]} {shapes}", ms, "one run"))


def rewriter_table(points: list[int], repeats: int) -> None:
    import meteornet.deploy as D

    print("\n### The export with and without onnxscript's pattern rewriter: ms (x eager's time)\n")
    print("| points | eager | with the rewriter | without (export_onnx) | export s, with / without |\n|---|---|---|---|---|")
    for n in points:
        pts, rgb, _ = scene(torch.Generator().manual_seed(0), 1, 2, n)
        model = create_model("meteornet_seg_m", num_frames=2).eval()
        inputs = {"points": pts, "features": rgb}
        d = Path(tempfile.mkdtemp())
        t0 = time.perf_counter()
        lean = D.export_onnx(model, inputs, d / "lean.onnx")
        t_lean = time.perf_counter() - t0
        export, optimize = torch.onnx.export, D._optimize
        try:
            torch.onnx.export = lambda *a, **k: export(*a, **{**k, "optimize": True})
            D._optimize = lambda m: None
            t0 = time.perf_counter()
            full = D.export_onnx(model, inputs, d / "full.onnx")
            t_full = time.perf_counter() - t0
        finally:
            torch.onnx.export, D._optimize = export, optimize
        s_full, s_lean = _session(full.path), _session(lean.path)
        feed = {k: v.numpy() for k, v in inputs.items()}
        if not np.array_equal(s_full.run(None, feed)[0], s_lean.run(None, feed)[0]):
            raise SystemExit("the two files' outputs differ")
        with torch.no_grad():
            ms = _times({"eager": lambda: model(**inputs), "with": lambda: s_full.run(None, feed),
                         "without": lambda: s_lean.run(None, feed)}, repeats)
        print(_row(f"2 x {n:,}", ms, "eager") + f" {t_full:.1f} / {t_lean:.1f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", nargs="+", choices=["fps", "runs", "rewriter"], default=["fps", "runs", "rewriter"])
    ap.add_argument("--points", type=int, nargs="+", default=[8192, 16384], help="points per frame (2 frames)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    import onnxruntime as ort

    print(f"CPU, torch {torch.__version__}, onnxruntime {ort.__version__}, {torch.get_num_threads()} threads; "
          f"medians of {args.repeats} round-robin calls")
    for part in args.parts:
        {"fps": fps_table, "runs": runs_table, "rewriter": rewriter_table}[part](args.points, args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
