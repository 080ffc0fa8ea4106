"""Scene flow on a real Argoverse 2 pair with ground truth: the baselines and a network trained on
the generated scenes, under the AV2 challenge's metrics.

    python benchmarks/eval_av2_flow.py [--checkpoint runs/fn3d/best.pt] [--log tests/data/real/av2_7fab2350]
                                       [--out results/av2-flow.md]

Rows: zero flow; ego-motion-only flow (``ego1_SE3_ego0 @ p - p`` from the log's ego motion: the
best a method can do that knows the ego motion and nothing else: exact on everything static,
blind to movers); and the checkpoint's network (without ``--checkpoint``: FlowNet3D trained on
``flow-synthetic-quick``, about 12 minutes on 2 cores, written to ``runs/av2-fn3d``).

The network was trained on 6 x 6 m generated scenes of 512 points per frame, so it is run as it
was trained: the evaluated region (50 m around the car in x and y) is cut into 6 x 6 m tiles, each
tile's points of both sweeps (the second sweep's within a margin of 1 m, centred on the tile) are
resampled to the network's points per frame, and its flow at those points is carried to every
point of the tile by inverse-distance weighting of the 3 nearest. Tiles with fewer than 16 points
in either sweep get zero flow (counted). One pair, one sensor, one city: a first real number, not
a benchmark.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
TILE, MARGIN, MIN_POINTS = 6.0, 1.0, 16


def network_flow(model, pair, num_points: int, seed: int = 0) -> tuple[np.ndarray, int, int]:
    """The network's flow of every point of sweep 0 (tiles, see the module doc); also the
    number of tiles run and of tiles given zero flow."""
    from meteornet import ops
    from meteornet.data.real.argoverse2_flow import EVAL_RANGE

    rng = np.random.default_rng(seed)
    p1, p2 = pair.points1.astype(np.float32), pair.points2.astype(np.float32)
    flow = np.zeros_like(p1)
    edges = np.arange(-EVAL_RANGE, EVAL_RANGE + 1e-6, TILE)
    run = empty = 0
    for x0 in edges[:-1]:
        for y0 in edges[:-1]:
            c = np.array([x0 + TILE / 2, y0 + TILE / 2, 0.0], np.float32)
            in1 = np.all(np.abs(p1[:, :2] - c[:2]) <= TILE / 2, axis=1)
            in2 = np.all(np.abs(p2[:, :2] - c[:2]) <= TILE / 2 + MARGIN, axis=1)
            if in1.sum() < MIN_POINTS or in2.sum() < MIN_POINTS:
                empty += int(in1.any())
                continue
            a, b = p1[in1] - c, p2[in2] - c
            ia = rng.choice(len(a), num_points, replace=len(a) < num_points)
            ib = rng.choice(len(b), num_points, replace=len(b) < num_points)
            pts = torch.from_numpy(np.stack([a[ia], b[ib]]))[None]
            with torch.no_grad():
                f = model(pts)  # (1, n, 3): the flow of the first frame's sampled points
                full = ops.idw_interpolate(torch.from_numpy(a)[None], pts[:, 0], f, k=3)[0]
            flow[in1] = full.numpy()
            run += 1
    return flow, run, empty


def main(argv: list[str] | None = None) -> int:
    from meteornet.data.real.argoverse2_flow import av2_flow_metrics, read_av2_flow_pair
    from meteornet.engine.run import load_run

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", default=str(REPO / "tests" / "data" / "real" / "av2_7fab2350"))
    ap.add_argument("--checkpoint", help="a two-frame scene-flow checkpoint (default: train FlowNet3D on flow-synthetic-quick)")
    ap.add_argument("--out", help="also write the table to this markdown file")
    args = ap.parse_args(argv)
    ckpt = args.checkpoint
    if ckpt is None:
        run = REPO / "runs" / "av2-fn3d"
        ckpt = run / "best.pt"
        if not ckpt.exists():
            subprocess.run([sys.executable, "-m", "meteornet", "train", "--preset", "flow-synthetic-quick",
                            "model.name=flownet3d", "num_frames=2", "--out", str(run)], check=True)
    pair = read_av2_flow_pair(args.log)
    loaded = load_run(ckpt)
    model = loaded.model.float().eval()
    n = int(loaded.rc.data.params.get("num_points", 512))
    t0 = time.perf_counter()
    net, tiles, empty = network_flow(model, pair, n)
    seconds = time.perf_counter() - t0
    rows = [("zero flow", av2_flow_metrics(np.zeros_like(pair.flow), pair)),
            ("ego motion only (exact, from the log)", av2_flow_metrics(pair.ego_flow(), pair)),
            (f"{loaded.rc.model['name']} trained on generated scenes ({Path(ckpt).parent.name})", av2_flow_metrics(net, pair))]
    m = rows[0][1]
    lines = [f"Argoverse 2 log {Path(args.log).name}: sweeps {pair.timestamps[0]} -> {pair.timestamps[1]}, "
             f"{len(pair.points1):,} points of the first sweep; evaluated: {m['num_points']:,} (not ground, |x|, |y| <= 50 m): "
             f"{m['num_foreground_dynamic']} foreground dynamic, {m['num_foreground_static']} foreground static, "
             f"{m['num_background_static']:,} background static.", "",
             "| flow | EPE3D (m) | Acc(0.05) | Acc(0.1) | EPE FD (m) | EPE FS (m) | EPE BS (m) | three-way EPE (m) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in rows:
        lines.append(f"| {name} | {r['epe3d']:.4f} | {100 * r['acc_strict']:.1f} % | {100 * r['acc_relax']:.1f} % | "
                     f"{r['epe_foreground_dynamic']:.4f} | {r['epe_foreground_static']:.4f} | "
                     f"{r['epe_background_static']:.4f} | {r['epe_three_way']:.4f} |")
    lines += ["", f"The network ran on {tiles} tiles of {TILE:g} x {TILE:g} m ({n} points per frame each; "
              f"{empty} tiles with fewer than {MIN_POINTS} points got zero flow) in {seconds:.1f} s."]
    text = "\n".join(lines)
    print(text)
    if args.out:
        from meteornet.utils.atomic import atomic_write_text

        head = ("# Scene flow on a real Argoverse 2 pair\n\n"
                f"`python benchmarks/eval_av2_flow.py --checkpoint {ckpt}` (CPU, torch {torch.__version__}). What the rows "
                "mean: docs/real_data.md.\n\n")
        atomic_write_text(Path(args.out), head + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
