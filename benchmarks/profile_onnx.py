"""Where ONNX Runtime's time goes in a MeteorNet forward: every sampling and neighbour-search op
the network calls, exported alone at the size the network calls it with and timed in ONNX
Runtime beside the op's own kernel; the rest of the graph is the whole minus those.

    python benchmarks/profile_onnx.py [--model meteornet_seg_m] [--frames 2] [--points 8192 16384]
                                      [--repeats 5] [--grid-only] [--chunks-only]

The calls are captured from one eager forward (a ``TorchDispatchMode`` that records every
``torch.ops.meteornet.*`` call with its arguments); each is wrapped in a module that makes only
that call, exported with the package's ONNX translations (``meteornet.deploy.onnx_ops``), and
run by ONNX Runtime's CPU provider on the captured inputs; outputs are checked equal to the
kernel's. Medians of ``--repeats`` round-robin calls. The whole network is timed the same way
(eager and ``meteornet.deploy.export_onnx``'s file).

Last, what a uniform grid in the graph could save the first layer's ball query (2,048 centres,
radius 0.98 m, cells of the radius, the 27 cells around each centre): the candidates per
centre (mean, max) against the dense block's N, on the benchmark scene and on a simulated
HDL-64E street sweep (two frames subsampled to the same size; needs the ``lidar`` extra). A
graph has static shapes per node, so its candidate block is padded to the largest count:
per centre (max) or per cell (27 x the fullest cell).

``--chunks-only``: does cutting a dense block into query chunks help ONNX Runtime (each chunk's
block in cache)? The last propagation's 3-NN (16,384 queries x 2,048 points) as one graph that
computes the block whole or in 4 .. 256 static query slices, each followed by its ``TopK``.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_models import scene  # noqa: E402

from meteornet.deploy import export_onnx  # noqa: E402
from meteornet.models import create_model  # noqa: E402
from meteornet.utils import tune_malloc  # noqa: E402


class _Record(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.calls = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.namespace == "meteornet":
            self.calls.append((func, args, kwargs or {}))
        return func(*args, **(kwargs or {}))


class _One(torch.nn.Module):
    """One captured op call; its tensor arguments are the inputs."""

    def __init__(self, func, args, kwargs):
        super().__init__()
        self.func, self.args, self.kwargs = func, args, kwargs

    def forward(self, *tensors):
        it = iter(tensors)
        args = [next(it) if isinstance(a, torch.Tensor) else a for a in self.args]
        return self.func(*args, **self.kwargs)


def _median(fns: dict, repeats: int) -> dict[str, float]:
    times = collections.defaultdict(list)
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: 1e3 * statistics.median(v) for k, v in times.items()}


def _ort_session(path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.log_severity_level = 3  # errors only: not the shape notices of the FPS loop's outputs
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _op_in_onnx(func, args, kwargs, folder: Path, i: int):
    from meteornet.deploy.onnx_ops import translations

    tensors = tuple(a for a in args if isinstance(a, torch.Tensor))
    mod = _One(func, args, kwargs)
    prog = torch.export.export(mod, tensors)
    onnx_prog = torch.onnx.export(prog, tensors, dynamo=True, custom_translation_table=translations(), opset_version=18,
                                  verbose=False)
    path = folder / f"op{i}.onnx"
    onnx_prog.save(str(path))
    sess = _ort_session(path)
    names = [x.name for x in sess.get_inputs()]
    feed = {n: t.numpy() for n, t in zip(names, tensors)}
    return sess, feed


def _describe(func, args) -> str:
    name = func._schema.name.split("::")[-1]
    shapes = [tuple(a.shape) for a in args if isinstance(a, torch.Tensor)]
    scalars = [a for a in args if isinstance(a, (int, float)) and not isinstance(a, bool)]
    return f"{name} {' '.join('x'.join(map(str, s)) for s in shapes[:2])} {scalars[:2]}"


def _grid_row(name: str, pts: np.ndarray, centres: int, r: float) -> str:
    """Candidates of a cell-of-radius grid (27 cells per centre) for FPS centres of ``pts``."""
    from meteornet import ops

    q = pts[ops.farthest_point_sample(torch.from_numpy(pts)[None].float(), centres)[0].numpy()]
    lo = pts.min(0)
    cells = np.floor((pts - lo) / r).astype(np.int64)
    keys, counts = np.unique(cells, axis=0, return_counts=True)
    table = {tuple(k): c for k, c in zip(keys.tolist(), counts.tolist())}
    qc = np.floor((q - lo) / r).astype(np.int64)
    cand = np.zeros(len(q), np.int64)
    for o in np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij"), -1).reshape(-1, 3):
        cand += np.array([table.get(tuple(c), 0) for c in (qc + o).tolist()])
    N = len(pts)
    return (f"| {name} | {N:,} | {counts.max()} | {cand.mean():.0f} ({cand.mean() / N:.1%}) | {cand.max()} "
            f"({cand.max() / N:.1%}) | {27 * counts.max():,} ({27 * counts.max() / N:.0%}) |")


def grid_table(frames: int, sizes: list[int]) -> None:
    print("\n### A grid for the first ball query (2,048 centres, radius 0.98 m, 27 cells each)\n")
    print("| cloud | N | fullest cell | candidates per centre, mean | max | 27 x fullest cell |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        pts, _, _ = scene(torch.Generator().manual_seed(0), 1, frames, n)
        print(_grid_row(f"benchmark scene {frames} x {n:,}", pts.reshape(-1, 3).numpy(), 2048, 0.98))
    try:
        from meteornet.data.generated.lidar_sim import sensor, street, sweep
    except ImportError:  # pragma: no cover - the lidar extra
        print("(the HDL-64E rows need the lidar extra: pip install 'meteornet[lidar]')")
        return
    sc, rng = street(np.random.default_rng(0)), np.random.default_rng(0)
    sweeps = [sweep(sc, sensor("hdl64"), f, slices=1)["points"] for f in range(frames)]
    for n in sizes:
        sub = np.concatenate([f[rng.choice(len(f), n, replace=False)] for f in sweeps])
        print(_grid_row(f"HDL-64E street sweeps {frames} x {n:,}", sub, 2048, 0.98))


def _knn_graph(M: int, N: int, chunks: int, k: int = 3):
    from onnx import TensorProto as TP
    from onnx import helper as h

    c = M // chunks
    inits = [h.make_tensor("ax1", TP.INT64, [1], [1]), h.make_tensor("K", TP.INT64, [1], [k])]
    nodes = [h.make_node("Split", ["p"], ["px", "py", "pz"], axis=2, num_outputs=3)]
    nodes += [h.make_node("Transpose", [f"p{a}"], [f"pt{a}"], perm=[0, 2, 1]) for a in "xyz"]
    outs = []
    for i in range(chunks):
        inits += [h.make_tensor(f"s{i}", TP.INT64, [1], [i * c]), h.make_tensor(f"e{i}", TP.INT64, [1], [(i + 1) * c])]
        nodes += [h.make_node("Slice", ["q", f"s{i}", f"e{i}", "ax1"], [f"q{i}"]),
                  h.make_node("Split", [f"q{i}"], [f"q{i}x", f"q{i}y", f"q{i}z"], axis=2, num_outputs=3)]
        for a in "xyz":
            nodes += [h.make_node("Sub", [f"pt{a}", f"q{i}{a}"], [f"d{i}{a}"]),
                      h.make_node("Mul", [f"d{i}{a}", f"d{i}{a}"], [f"m{i}{a}"])]
        nodes += [h.make_node("Add", [f"m{i}x", f"m{i}y"], [f"a{i}"]), h.make_node("Add", [f"a{i}", f"m{i}z"], [f"d{i}"]),
                  h.make_node("TopK", [f"d{i}", "K"], [f"v{i}", f"i{i}"], axis=-1, largest=0, sorted=1)]
        outs.append(f"i{i}")
    nodes.append(h.make_node("Concat", outs, ["idx"], axis=1))
    g = h.make_graph(nodes, "knn", [h.make_tensor_value_info("q", TP.FLOAT, [1, M, 3]),
                                    h.make_tensor_value_info("p", TP.FLOAT, [1, N, 3])],
                     [h.make_tensor_value_info("idx", TP.INT64, None)], inits)
    return h.make_model(g, opset_imports=[h.make_opsetid("", 18)])


def chunk_table(repeats: int, M: int = 16384, N: int = 2048) -> None:
    import onnxruntime as ort

    gen = torch.Generator().manual_seed(0)
    feed = {"q": torch.rand(1, M, 3, generator=gen).numpy(), "p": torch.rand(1, N, 3, generator=gen).numpy()}
    sessions = {c: ort.InferenceSession(_knn_graph(M, N, c).SerializeToString(), providers=["CPUExecutionProvider"])
                for c in (1, 4, 16, 64, 256)}
    ref = sessions[1].run(None, feed)[0]
    same = {c: bool((s.run(None, feed)[0] == ref).all()) for c, s in sessions.items()}
    med = _median({c: (lambda s=s: s.run(None, feed)) for c, s in sessions.items()}, repeats)
    print(f"\n### A dense 3-NN block, {M:,} queries x {N:,} points, whole or in query chunks\n")
    print("| chunks | ms | ns per pair | same indices |")
    print("|---|---|---|---|")
    for c, ms in med.items():
        print(f"| {c} | {ms:.1f} | {ms * 1e6 / (M * N):.1f} | {'yes' if same[c] else 'NO'} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="meteornet_seg_m")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--points", type=int, nargs="+", default=[8192, 16384])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--grid-only", action="store_true", help="only the grid table")
    ap.add_argument("--chunks-only", action="store_true", help="only the dense block in query chunks")
    args = ap.parse_args(argv)
    if args.chunks_only:
        chunk_table(args.repeats)
        return 0
    if args.grid_only:
        grid_table(args.frames, args.points)
        return 0
    tune_malloc()
    import onnxruntime as ort

    print(f"{args.model}, {args.frames} frames, batch 1, CPU, torch {torch.__version__}, onnxruntime {ort.__version__}, "
          f"{torch.get_num_threads()} threads; medians of {args.repeats} round-robin calls")
    for n in args.points:
        pts, rgb, _ = scene(torch.Generator().manual_seed(0), 1, args.frames, n)
        model = create_model(args.model, num_frames=args.frames).eval()
        inputs = {"points": pts, "features": rgb} if int(getattr(model, "in_channels", 0) or 0) else {"points": pts}
        rec = _Record()
        with torch.no_grad(), rec:
            model(**inputs)
        rows = []
        with tempfile.TemporaryDirectory() as d, torch.no_grad():
            whole = export_onnx(model, inputs, Path(d) / "net.onnx")
            wsess = _ort_session(whole.path)
            wfeed = {k: v.numpy() for k, v in inputs.items()}
            med = _median({"eager": lambda: model(**inputs), "onnx": lambda: wsess.run(None, wfeed)}, args.repeats)
            for i, (func, a, kw) in enumerate(rec.calls):
                sess, feed = _op_in_onnx(func, a, kw, Path(d), i)
                want = func(*a, **kw)
                got = sess.run(None, feed)
                want = want if isinstance(want, (tuple, list)) else (want,)
                same = all(torch.equal(torch.from_numpy(g), w) for g, w in zip(got, want) if w.dtype == torch.long)
                m = _median({"k": lambda: func(*a, **kw), "o": lambda: sess.run(None, feed)}, args.repeats)
                rows.append((_describe(func, a), m["k"], m["o"], same))
        ops_k, ops_o = sum(r[1] for r in rows), sum(r[2] for r in rows)
        print(f"\n### {args.frames} x {n:,} points: eager {med['eager']:.1f} ms, ONNX Runtime {med['onnx']:.1f} ms "
              f"({med['onnx'] / med['eager']:.1f}x eager's time)\n")
        print("| op call (inputs; first scalars) | kernel ms | ONNX Runtime ms | ratio | same indices |")
        print("|---|---|---|---|---|")
        for desc, k, o, same in rows:
            print(f"| {desc} | {k:.2f} | {o:.2f} | {o / max(k, 1e-6):.1f}x | {'yes' if same else 'NO'} |")
        print(f"| all sampling and search ops | {ops_k:.1f} | {ops_o:.1f} | {ops_o / max(ops_k, 1e-6):.1f}x | |")
        rest_k, rest_o = med["eager"] - ops_k, med["onnx"] - ops_o
        print(f"| the rest of the graph (whole - ops) | {rest_k:.1f} | {rest_o:.1f} | {rest_o / max(rest_k, 1e-6):.1f}x | |")
    grid_table(args.frames, args.points)
    return 0


if __name__ == "__main__":
    sys.exit(main())
