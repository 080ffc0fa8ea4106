"""Scene flow on a real Argoverse 2 pair with ground truth: the baselines and a network trained on
the generated scenes, under the AV2 challenge's metrics.

    python benchmarks/eval_av2_flow.py [--checkpoint runs/fn3d/best.pt] [--log tests/data/real/av2_7fab2350]
                                       [--out results/av2-flow.md]

Rows: zero flow; ego-motion-only flow (``ego1_SE3_ego0 @ p - p`` from the log's ego motion: the
best a method can do that knows the ego motion and nothing else: exact on everything static,
blind to movers); and the checkpoint's network (without ``--checkpoint``: FlowNet3D trained on
``flow-synthetic-quick``, about 12 minutes on 2 cores, written to ``runs/av2-fn3d``).

The network was trained on 6 x 6 m generated scenes of 512 points per frame, so it is run as it
was trained, as ``meteornet eval --labelled`` runs it (:mod:`meteornet.engine.extent`): the sweep
is cut into tiles of the trained extent, each tile's points of both sweeps (the second sweep's
within a sixth of a tile around it, centred on the tile) are resampled to the network's points per
frame, and its flow at those points is carried to every point of the tile by inverse-distance
weighting of the 3 nearest. Tiles with fewer than 16 points in either sweep get zero flow
(counted). One pair, one sensor, one city: a first real number, not a benchmark.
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


def network_flow(checkpoint, pair, seed: int = 0) -> tuple[np.ndarray, int, int, float]:
    """The network's flow of every point of sweep 0, as ``meteornet eval --labelled`` runs it
    (:func:`meteornet.engine.real_eval.network_flow`: tiles of the trained extent); also the tiles
    run, the tiles given zero flow, and the tile side."""
    from meteornet.engine.predict import _Loaded
    from meteornet.engine.real_eval import network_flow as run

    loaded = _Loaded(checkpoint, "cpu", None)
    flow, info = run(loaded, pair.points1, pair.points2, np.random.default_rng(seed))
    side = float(info["note"].split("tiles of ")[1].split(" x")[0]) if info["tiles"] else float("nan")
    return flow, info["tiles"], info["tiles_skipped"], side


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
    n = int(loaded.rc.data.params.get("num_points", 512))
    t0 = time.perf_counter()
    net, tiles, empty, side = network_flow(ckpt, pair)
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
    lines += ["", f"The network ran on {tiles} tiles of {side:.3g} x {side:.3g} m ({n} points per frame each; "
              f"{empty} tiles with fewer than 16 points got zero flow) in {seconds:.1f} s."]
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
