"""Generated LiDAR sweeps beside real recordings: points per sweep, ranges, points per ring, ground,
moving points and flow magnitudes (:func:`meteornet.data.generated.lidar_sim.stats.sweep_statistics`),
and bird's-eye pictures of a real sweep beside a generated one.

    python benchmarks/lidar_realism.py [--av2 LOG] [--ouster NPZ] [--seeds 0 1 2 3 4]
        [--out results/lidar-realism.md] [--pictures docs/img]

* Argoverse 2 (``--av2``, default the test copy ``tests/data/real/av2_7fab2350``, every 4th
  point of its sweeps; pass the full log folder for the full sweep): two VLP-32C stacked (64
  rings, ``laser_number``), points in the ego frame; ranges from the upper LiDAR's position
  (its calibration); moving = the ``dynamic`` label; flow and ego flow from the flow labels and
  the ego motion. Beside it the simulated ``av2`` head (the 64 elevations measured in that
  recording), the same with the ego driving as slowly as in that recording (0.5-1 m/s), and the
  HDL-64E.
* Ouster OS-1-128 (``--ouster``: the first scan of the test pcap decoded by
  ``benchmarks/decode_ouster_scan.py``: points with a return, ring = image row). Beside it the
  simulated 128-beam head ``os128``. No labels or flow in that recording.

Generated: one sweep (frame 1, 16 rolling-shutter slices) of the street of each seed; the table
gives the mean over seeds and their range (min-max).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
AV2 = ROOT / "tests/data/real/av2_7fab2350"
OUSTER = ROOT / "tests/data/real/ouster_os1_128_pcap/first_scan_decoded.npz"
GROUND = ("road", "sidewalk", "lanemarking")


def av2_sweep(log: Path) -> tuple[dict, np.ndarray]:
    import pyarrow.feather as feather

    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair
    from meteornet.data.generated.lidar_sim.stats import sweep_statistics

    pair = read_av2_flow_pair(log)
    files = sorted((log / "sensors" / "lidar").glob("*.feather"), key=lambda f: int(f.stem))
    ring = feather.read_table(files[0], columns=["laser_number"])["laser_number"].to_numpy()
    cal = feather.read_table(log / "calibration" / "egovehicle_SE3_sensor.feather").to_pydict()
    up = cal["sensor_name"].index("up_lidar")
    origin = (cal["tx_m"][up], cal["ty_m"][up], cal["tz_m"][up])
    st = sweep_statistics(pair.points1, ring=ring, num_rings=64, origin=origin, moving=pair.dynamic, flow=pair.flow,
                          ego_flow=pair.ego_flow(), ground=pair.is_ground)
    st["ego speed m/s"] = float(np.linalg.norm(pair.ego_motion[:3, 3]) / ((pair.timestamps[1] - pair.timestamps[0]) * 1e-9))
    return st, pair.points1 - np.asarray(origin, dtype=np.float32)


def ouster_scan(path: Path) -> tuple[dict, np.ndarray]:
    from meteornet.data.generated.lidar_sim.stats import sweep_statistics

    with np.load(path) as z:
        xyz, ring, rows = z["xyz_0"].astype(np.float32), z["ring_0"], int(z["rows"])
        columns = int(z["columns"])
    st = sweep_statistics(xyz, ring=ring, num_rings=rows)
    st["returns of rays %"] = 100.0 * len(xyz) / (rows * columns)
    return st, xyz


def simulated(name: str, seeds: list[int], ego_speed=(5.0, 15.0)) -> tuple[list[dict], np.ndarray]:
    from meteornet.data.generated.lidar_sim import CLASSES, StreetConfig, sensor, street, sweep
    from meteornet.data.generated.lidar_sim.scene import to_frame
    from meteornet.data.generated.lidar_sim.stats import sweep_statistics

    sen = sensor(name)
    ground = [CLASSES.index(c) for c in GROUND]
    rows, first = [], None
    for s in seeds:
        rng = np.random.default_rng(s)
        scene = street(rng, StreetConfig(ego_speed=ego_speed))
        sw = sweep(scene, sen, 1, slices=16, rng=rng)
        ego_flow = to_frame(scene.sensor_pose(sw["time"] + 1.0 / sen.rate_hz), sw["world"]) \
            - to_frame(scene.sensor_pose(sw["time"]), sw["world"])
        st = sweep_statistics(sw["points"], ring=sw["ring"], num_rings=sen.rings, flow=sw["flow"], ego_flow=ego_flow,
                              ground=np.isin(sw["label"], ground))
        st["returns of rays %"] = 100.0 * len(sw["points"]) / (sen.rings * sen.columns)
        st["ego speed m/s"] = float(scene.ego_speed)
        rows.append(st)
        first = sw["points"] if first is None else first
    return rows, first


KEYS = ["points", "returns of rays %", "range p10 m", "range p50 m", "range p90 m", "range 0-10 m %", "range 10-20 m %",
        "range 20-40 m %", "range 40-80 m %", "range 80+ m %", "rings with points", "points per ring p10",
        "points per ring p50", "points per ring p90", "ground %", "moving %", "flow p50 m", "flow p90 m",
        "object flow p50 m", "object flow p90 m", "ego speed m/s"]


def _cell(v: float) -> str:
    if v != v:
        return "-"
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.2f}" if abs(v) < 10 else f"{v:.1f}"


def _sim_cell(rows: list[dict], k: str) -> str:
    v = np.array([r.get(k, float("nan")) for r in rows], dtype=np.float64)
    if np.all(np.isnan(v)):
        return "-"
    return f"{_cell(float(np.nanmean(v)))} ({_cell(float(np.nanmin(v)))}-{_cell(float(np.nanmax(v)))})"


def table(columns: list[tuple[str, dict | list[dict]]]) -> str:
    lines = ["| statistic | " + " | ".join(n for n, _ in columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for k in KEYS:
        cells = [_sim_cell(v, k) if isinstance(v, list) else _cell(v.get(k, float("nan"))) for _, v in columns]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--av2", type=Path, default=AV2, help="an Argoverse 2 log folder with flow_labels.feather")
    ap.add_argument("--ouster", type=Path, default=OUSTER, help="a decoded Ouster scan (.npz)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", type=Path, help="write the tables (markdown) here")
    ap.add_argument("--pictures", type=Path, help="write lidar-realism-av2.png and lidar-realism-ouster.png here")
    args = ap.parse_args(argv)
    from meteornet.show import write_clouds
    from meteornet.utils.atomic import atomic_write_text

    av2, av2_pts = av2_sweep(args.av2)
    hdl, hdl_pts = simulated("hdl64", args.seeds)
    sav2, sav2_pts = simulated("av2", args.seeds)
    slow, _ = simulated("av2", args.seeds, ego_speed=(0.5, 1.0))
    ous, ous_pts = ouster_scan(args.ouster)
    o128, o128_pts = simulated("os128", args.seeds)
    seeds = ", ".join(map(str, args.seeds))
    text = (f"Real sweeps beside generated ones (`python benchmarks/lidar_realism.py`; generated: street seeds {seeds}, "
            f"frame 1, 16 slices; mean over the seeds, min-max in brackets). Argoverse 2 log `{args.av2.name}`.\n\n"
            + table([("Argoverse 2 (2 x VLP-32C)", av2), ("generated av2 (its 64 elevations)", sav2),
                     ("generated av2, ego 0.5-1 m/s", slow), ("generated hdl64", hdl)])
            + f"\nOuster OS-1-128 scan `{args.ouster.name}` (no labels or flow) beside the generated 128-beam head:\n\n"
            + table([("Ouster OS-1-128", ous), ("generated os128", o128)]))
    print(text)
    if args.out:
        atomic_write_text(args.out, "# LiDAR realism: generated sweeps beside real recordings\n\n" + text)
    if args.pictures:
        lim = 45.0
        write_clouds([("Argoverse 2 sweep (real)", av2_pts), ("generated av2-like sweep", sav2_pts),
                      ("generated HDL-64E sweep", hdl_pts)],
                     args.pictures / "lidar-realism-av2.png", extent=lim)
        write_clouds([("Ouster OS-1-128 scan (real)", ous_pts), ("generated 128-beam sweep", o128_pts)],
                     args.pictures / "lidar-realism-ouster.png", extent=lim)
        print(f"wrote {args.pictures / 'lidar-realism-av2.png'} and {args.pictures / 'lidar-realism-ouster.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
