"""Scene flow on the real Ouster OS-1-128 scans whose sensor poses are known, against the flow those
poses give a static world.

``tests/data/real/ouster_os1_128_pcap/three_scans.npz`` holds the three scans of ouster-sdk's test pcap
(every 4th return, float32, sensor frame) and ``poses_kitti.txt`` their poses (KITTI layout: the 3 x 4
sensor-to-world matrix of each scan). The world the sensor scanned is taken as static, so the flow of a
point ``p`` of scan 1 towards scan 2 is ``inv(P_2) P_1 p - p``. Each checkpoint runs as ``meteornet
predict`` runs it (the frames as recorded; a network trained with the ego motion removed measures it
by ICP), on scans 1, 2 (2 frames) or 0, 1, 2 (3 frames); the table gives its EPE over the points it
returns, the share under 5 / 10 cm, and beside it zero flow and the poses' own motion measured by ICP.
The poses are an estimate too (they are not said to be survey-grade): ICP on the raw scans and the
poses differ by about 2 cm per 0.25 m step, which bounds what the figure can resolve.

    python benchmarks/eval_ouster_poses.py pretrained:flownet3d-lidar-ego-2f pretrained:meteornet-flow-lidar-ego-3f
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "real" / "ouster_os1_128_pcap"


def load_scans(folder: Path = DATA) -> tuple[list[np.ndarray], np.ndarray]:
    z = np.load(folder / "three_scans.npz")
    scans = [z[f"xyz_{k}"].astype(np.float32) for k in range(3)]
    P = np.loadtxt(folder / "poses_kitti.txt").reshape(-1, 3, 4)
    P = np.concatenate([P, np.tile([[[0.0, 0.0, 0.0, 1.0]]], (len(P), 1, 1))], 1)
    return scans, P


def pose_flow(points: np.ndarray, P: np.ndarray, a: int, b: int) -> np.ndarray:
    """The flow of scan ``a``'s ``points`` towards scan ``b`` in a static world."""
    m = np.linalg.inv(P[b]) @ P[a]
    return points @ m[:3, :3].T + m[:3, 3] - points


def score(flow: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Over the points with a flow (a tile too sparse to run leaves NaN: ``meteornet.engine.extent``)."""
    ok = np.isfinite(flow).all(1)
    err = np.linalg.norm(flow[ok] - truth[ok], axis=1)
    return {"epe": float(err.mean()), "acc5": float((err < 0.05).mean()), "acc10": float((err < 0.10).mean()),
            "points": int(ok.sum()), "of": int(len(ok))}


def predict_last(checkpoint: str, scans: list[np.ndarray], tmp: Path) -> tuple[Path, int]:
    """``meteornet predict`` of ``checkpoint`` on the last T of ``scans`` (T its frame count):
    the output file and T."""
    from meteornet.cli import main
    from meteornet.engine.run import load_run

    frames = load_run(checkpoint).rc.num_frames
    inputs = []
    for k in range(len(scans) - frames, len(scans)):
        np.save(tmp / f"scan{k}.npy", scans[k])
        inputs.append(str(tmp / f"scan{k}.npy"))
    out = tmp / f"{frames}f.npz"
    if main(["predict", "--checkpoint", checkpoint, "--input", *inputs, "--output", str(out)]) != 0:
        raise SystemExit(f"predict failed for {checkpoint}")
    return out, frames


def run(checkpoint: str, scans: list[np.ndarray], tmp: Path) -> tuple[np.ndarray, np.ndarray]:
    """``meteornet predict`` of ``checkpoint`` on the scans its frame count needs: the points of
    scan 1 it scored and their flow towards scan 2."""
    out, _ = predict_last(checkpoint, scans, tmp)
    with np.load(out) as z:
        return z["points"].astype(np.float64), z["flow"].astype(np.float64)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    a = ap.parse_args(argv)
    from meteornet.engine.ego import measure_ego

    scans, P = load_scans()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for ck in a.checkpoints:
            pts, flow = run(ck, scans, Path(d))
            rows.append((ck, score(flow, pose_flow(pts, P, 1, 2))))
    pts = scans[1].astype(np.float64)
    truth = pose_flow(pts, P, 1, 2)
    icp = measure_ego(scans[1], scans[2])
    rows.append(("ICP's rigid motion alone", score(pts @ icp[:3, :3].T + icp[:3, 3] - pts, truth)))
    rows.append(("zero flow", score(np.zeros_like(pts), truth)))
    print("| flow of scan 1 -> 2 | EPE m | < 5 cm % | < 10 cm % | points scored |\n|---|---:|---:|---:|---:|")
    for name, s in rows:
        print(f"| {name} | {s['epe']:.4f} | {100 * s['acc5']:.1f} | {100 * s['acc10']:.1f} | {s['points']:,} of {s['of']:,} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
