"""A segmentation network on the real Ouster OS-1-128 scans: does it call the ground ground and the
rest not? No labelled real sequence of several sweeps is on these machines, so the measurement is
against the one class a scan labels itself: the ground, the points within 0.15 m of the ground plane
fitted to the scan (least squares on the lowest returns, refitted three times on the points near it).

``tests/data/real/ouster_os1_128_pcap/three_scans.npz`` (every 4th return of ouster-sdk's test pcap,
sensor frame): each checkpoint runs as ``meteornet predict`` runs it, on the last T scans (a network
trained with the ego motion removed has it measured by ICP), and labels the newest. The table gives,
within 30 m: the ground's precision, recall and IoU for the network's ground classes (road,
sidewalk, lanemarking), and the share of every class among the points above the plane.

    python benchmarks/eval_seg_ground.py pretrained:meteornet-seg-lidar-xyz-3f
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_ouster_poses import load_scans, predict_last  # noqa: E402 - the same scans, run the same way
GROUND_CLASSES = ("road", "sidewalk", "lanemarking")
NEAR, REACH = 0.15, 30.0


def ground_plane(xyz: np.ndarray) -> np.ndarray:
    """(a, b, c): z = a x + b y + c fitted to the lowest returns, then to the points near it."""
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    keep = (r > 2.0) & (r < REACH) & (xyz[:, 2] < np.quantile(xyz[:, 2], 0.3))
    for _ in range(4):
        A = np.c_[xyz[keep, 0], xyz[keep, 1], np.ones(int(keep.sum()))]
        coef, *_ = np.linalg.lstsq(A, xyz[keep, 2], rcond=None)
        resid = xyz[:, 2] - (xyz[:, 0] * coef[0] + xyz[:, 1] * coef[1] + coef[2])
        keep = (np.abs(resid) < 0.3) & (r < REACH)
    return coef


def measure(points: np.ndarray, labels: np.ndarray, names: list[str]) -> dict:
    coef = ground_plane(points)
    height = points[:, 2] - (points[:, 0] * coef[0] + points[:, 1] * coef[1] + coef[2])
    near = np.hypot(points[:, 0], points[:, 1]) < REACH
    truth = (np.abs(height) < NEAR)[near]
    called = np.isin(labels, [names.index(c) for c in GROUND_CLASSES if c in names])[near]
    tp = float((truth & called).sum())
    above = (height > NEAR)[near]
    shares = {n: float((labels[near][above] == k).mean()) for k, n in enumerate(names)}
    return {"ground_precision": tp / max(called.sum(), 1), "ground_recall": tp / max(truth.sum(), 1),
            "ground_iou": tp / max((truth | called).sum(), 1), "points": int(near.sum()),
            "ground_share": float(truth.mean()), "above": {k: v for k, v in shares.items() if v >= 0.005}}


def run(checkpoint: str, tmp: Path) -> dict:
    out, T = predict_last(checkpoint, load_scans()[0], tmp)
    with np.load(out) as r:
        return measure(r[f"points_{T - 1}"][:, :3].astype(np.float64), r["labels"], [str(n) for n in r["class_names"]])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    a = ap.parse_args(argv)
    print("| checkpoint | points within 30 m | ground share | ground precision | recall | IoU | above the ground |")
    print("|---|---:|---:|---:|---:|---:|---|")
    with tempfile.TemporaryDirectory() as d:
        for ck in a.checkpoints:
            m = run(ck, Path(d))
            above = ", ".join(f"{k} {v:.0%}" for k, v in sorted(m["above"].items(), key=lambda kv: -kv[1]))
            print(f"| {ck} | {m['points']:,} | {m['ground_share']:.1%} | {m['ground_precision']:.3f} | "
                  f"{m['ground_recall']:.3f} | {m['ground_iou']:.3f} | {above} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
