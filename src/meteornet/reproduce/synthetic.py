"""``meteornet reproduce synthetic``: the paper's comparisons on the embedded datasets.

For each task, the runs below start from the task's preset (``<task>-synthetic-quick``
with ``--quick``, the default, or ``<task>-synthetic`` with ``--full``) and change only
the model and the number of frames; every run trains from scratch with the same data,
seed and schedule and is evaluated on the test split with its best-validation checkpoint:

* action: PointNet++ (1 frame) and MeteorNet-cls at 1 / 4 / 8 / 12 frames, clip and
  sequence accuracy (sequence = summed softmax of all its clips);
* seg: PointNet++ (1 frame) and MeteorNet-seg at 1 / 2 / 3 frames with direct grouping
  and at 2 / 3 frames with chained-flow grouping (ground-truth backward flow), mIoU and
  per-class IoU on the newest frame;
* flow: zero flow, FlowNet3D (2 frames), MeteorNet-flow at 3 / 4 frames with direct and
  with chained-flow grouping, EPE / accuracy / outliers on the reference frame.

With ``--data lidar`` the seg and flow grids run on the ray-cast LiDAR streets instead
(``lidar-seg`` / ``lidar-flow`` presets, ``-quick`` variants; docs/lidar_sim.md), the flow
grid adds three baselines (:mod:`.flow_baselines`: ``mean_flow``, the training split's mean flow
vector everywhere, ``icp_flow``, the rigid motion ICP finds between the two newest frames, and
``ego_flow``, the flow of a static world under the true ego motion), rows ``*_icpflows`` (each
chained-grouping network scored with ICP's backward flows in place of the exact ones) and
``*_icptrained`` (chained grouping trained and scored on ICP's, ``data.backward_flow=icp``), and
its table the EPE and accuracy on points of moving objects; the
generated items are made once, in ``--jobs`` processes, into ``OUT/data-cache``.

The generated sequences have the preset's ``data.params.num_frames`` frames and a run of T
frames sees their last T, so all runs of a task are scored on the same frames. Runs are
kept in ``OUT/<task>/<run>/``: a finished run is read back (refused, naming the differences,
if it was made with other settings), an interrupted one resumed.
With ``--seeds 0 1 2`` every run trains once per seed (the training seed: initial weights,
shuffling and augmentation; the data stay the same) in ``OUT/<task>/<run>_seed<k>/``, and
the table adds each run's mean and sample standard deviation over its seeds.
Writes ``OUT/<task>_table.md`` and ``OUT/<task>_results.csv`` (atomically); ``--with CSV``
adds the rows of such CSVs written elsewhere (:mod:`.results_csv`).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import statistics
import time
from pathlib import Path

import yaml

from ..config import as_run_config, resolve_config, to_yaml
from ..data.registry import class_names
from ..engine.run_folder import config_changes, may_change
from ..engine.trainer import fit
from ..utils.atomic import atomic_write_text
from .flow_baselines import BASELINES
from .results_csv import join, read_results_csv, results_csv

GRIDS: dict[str, list[tuple[str, list[str]]]] = {
    "action": [
        ("pointnet2_1f", ["model.name=pointnet2_cls", "num_frames=1"]),
        ("meteornet_1f", ["num_frames=1"]),
        ("meteornet_4f", ["num_frames=4"]),
        ("meteornet_8f", ["num_frames=8"]),
        ("meteornet_12f", ["num_frames=12"]),
    ],
    "seg": [
        ("pointnet2_1f", ["model.name=pointnet2_seg", "num_frames=1"]),
        ("meteornet_direct_1f", ["num_frames=1"]),
        ("meteornet_direct_2f", ["num_frames=2"]),
        ("meteornet_direct_3f", ["num_frames=3"]),
        ("meteornet_chained_2f", ["num_frames=2", "model.grouping=chained"]),
        ("meteornet_chained_3f", ["num_frames=3", "model.grouping=chained"]),
    ],
    "flow": [
        ("zero_flow", ["num_frames=2"]),
        ("flownet3d_2f", ["model.name=flownet3d", "num_frames=2"]),
        ("meteornet_direct_3f", ["num_frames=3"]),
        ("meteornet_direct_4f", ["num_frames=4"]),
        ("meteornet_chained_3f", ["num_frames=3", "model.grouping=chained"]),
        ("meteornet_chained_4f", ["num_frames=4", "model.grouping=chained"]),
    ],
}
PRESET = {"action": "action-synthetic", "seg": "seg-synthetic", "flow": "flow-synthetic"}
LIDAR_PRESET = {"seg": "lidar-seg", "flow": "lidar-flow"}


def grid(task: str, data: str = "synthetic") -> list[tuple[str, list[str]]]:
    """The runs of ``task``'s table on ``data`` (synthetic | lidar)."""
    runs = list(GRIDS[task])
    if data == "lidar" and task == "flow":  # driving data: the prior of the drive, odometry by ICP, the oracle's
        runs[1:1] = [("mean_flow", ["num_frames=2"]), ("icp_flow", ["num_frames=2"]), ("ego_flow", ["num_frames=2"])]
        # chained grouping's networks scored again with backward flows a deployed system has (ICP's),
        # and trained and scored on them
        chained = [(label, o) for label, o in runs if "model.grouping=chained" in o]
        runs += [(f"{label}{ICP_FLOWS}", o) for label, o in chained]
        runs += [(f"{label}_icptrained", [*o, "data.backward_flow=icp"]) for label, o in chained]
    return runs


#: the suffix of a derived row: its network (the label without it) scored with ICP's backward flows
ICP_FLOWS = "_icpflows"


def _icp_scored(folder: Path, source: Path) -> dict:
    """The finished chained-grouping run ``source`` scored on its evaluation split with each
    frame's backward flow estimated by ICP (``meteornet eval --backward-flow icp``)."""
    from ..engine.build import make_loader
    from ..engine.evaluate import evaluate
    from ..engine.run import load_run
    from ..engine.trainer import plain

    done = _finished(source)
    if done is None:
        raise ValueError(f"{folder.name} scores the finished run {source}, which is not there: run {source.name} first")
    run = load_run(source / "best.pt")
    run.task.backward_flow = "icp"
    metrics = plain(evaluate(run.model, run.task, make_loader(run.dataset(run.rc.eval.split), 8), run.device))
    res = {**done, "run": str(source), "train_seconds": 0.0, "metrics": metrics}
    atomic_write_text(folder / "results.json", json.dumps(res, indent=2))
    return res


def _finished(folder: Path) -> dict | None:
    """The results of a finished run of the grid (its ``results.json``), or None."""
    done = folder / "results.json"
    return json.loads(done.read_text()) if done.exists() else None


def _check_same(folder: Path, cfg: dict) -> None:
    """Refuse a finished run whose stored configuration differs from this grid's (a newer
    preset, other overrides) in anything but what a resume may change: its row would be stale."""
    stored = folder / "config.yaml"
    if not stored.exists():
        return
    changes = {k: v for k, v in config_changes(yaml.safe_load(stored.read_text()), as_run_config(cfg)).items()
               if not may_change(k)}
    if changes:
        flat = []
        for k, (a, b) in changes.items():  # a dict section (data.params): its keys that differ
            if isinstance(a, dict) and isinstance(b, dict):
                flat += [(f"{k}.{j}", a.get(j), b.get(j)) for j in sorted(set(a) | set(b)) if a.get(j) != b.get(j)]
            else:
                flat.append((k, a, b))
        said = "; ".join(f"{k}: {a!r} there, {b!r} now" for k, a, b in flat[:6])
        raise ValueError(f"{folder} holds a finished run of other settings ({said}): delete it, or give "
                         "another --out, to run it with these")


def _run(task: str, label: str, overrides: list[str], preset: str, out: Path, extra: list[str]) -> dict:
    folder = out / task / label
    cfg = resolve_config(preset=preset, overrides=[*overrides, *extra, f"name={label}", f"out_dir={folder}"])
    done = _finished(folder)
    if done is not None:
        _check_same(folder, cfg)
        return done
    if ICP_FLOWS in label:
        return _icp_scored(folder, out / task / label.replace(ICP_FLOWS, ""))
    if label in BASELINES:
        rc = as_run_config(cfg)
        metrics = BASELINES[label](rc)
        res = {"run": str(folder), "parameters": 0, "train_seconds": 0.0, "seconds_per_epoch": 0.0, "epochs_done": 0,
               "split": rc.eval.split, "metrics": metrics}
        atomic_write_text(folder / "config.yaml", to_yaml(cfg))  # what it was scored on, checked when read back
        atomic_write_text(folder / "results.json", json.dumps(res, indent=2))
        return res
    return fit(cfg, resume=(folder / "last.pt").exists())


SUMMARY = {"action": [("clip acc %", "clip_acc", True), ("sequence acc %", "seq_acc", True)],
           "seg": [("mIoU %", "miou", True), ("mAcc %", "macc", True)],
           "flow": [("EPE m", "epe", False), ("Acc(0.05/5%) %", "acc_strict", True),
                    ("Acc(0.1/10%) %", "acc_relaxed", True), ("outliers >0.3 m %", "outlier@0.3", True)]}


MOVING = [("EPE moving m", "epe_moving", False), ("Acc(0.1/10%) moving %", "acc_relaxed_moving", True)]


def _seed_summary(task: str, rows: list[tuple[str, dict]]) -> str:
    """Mean +- sample standard deviation over the seeds of each run with more than one."""
    groups: dict[str, list[dict]] = {}
    for label, r in rows:
        if "_seed" in label:
            groups.setdefault(label.rsplit("_seed", 1)[0], []).append(r)
    groups = {k: v for k, v in groups.items() if len(v) > 1}
    if not groups:
        return ""
    cols = SUMMARY[task] + (MOVING if all("epe_moving" in r["metrics"] for v in groups.values() for r in v) else [])
    out = io.StringIO()
    out.write("\nMean +- sample standard deviation over seeds:\n\n")
    out.write("| run | seeds | " + " | ".join(c[0] for c in cols) + " | median train s |\n")
    out.write("|---|---" + "|---" * len(cols) + "|---|\n")
    for label, rs in groups.items():
        cells = []
        for _, key, pct in cols:
            vals = [float(r["metrics"][key]) * (100 if pct else 1) for r in rs]
            cells.append(f"{statistics.fmean(vals):.{1 if pct else 3}f} +- {statistics.stdev(vals):.{1 if pct else 3}f}")
        secs = statistics.median(float(r["train_seconds"]) for r in rs)
        out.write(f"| {label} | {len(rs)} | " + " | ".join(cells) + f" | {secs:.0f} |\n")
    return out.getvalue()


def _median_epoch_seconds(res: dict) -> float:
    """Median of the epochs' wall times in the run's history.csv (robust to an epoch slowed
    by something else on the machine); the mean from results.json when there is none."""
    hist = Path(res["run"]) / "history.csv" if res.get("run") else None
    if hist is None or not hist.exists():  # a row read from a results CSV (--with) carries its median
        return float(res.get("median_seconds_per_epoch", res.get("seconds_per_epoch", 0.0)))
    with hist.open() as f:
        secs = sorted(float(r["seconds"]) for r in csv.DictReader(f) if r.get("seconds"))
    if not secs:
        return 0.0
    mid = len(secs) // 2
    return secs[mid] if len(secs) % 2 else (secs[mid - 1] + secs[mid]) / 2


def _fmt(v, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    return f"{100 * v:.1f}" if pct else f"{v:.3f}"


def _table(task: str, rows: list[tuple[str, dict]], preset: str, classes: list[str] | None = None, command: str = "") -> str:
    out = io.StringIO()
    out.write(f"Test split of `{preset}` (commands: `meteornet reproduce synthetic --task {task}{command}`).\n\n")
    if task == "action":
        out.write("| run | frames | params | clip acc % | sequence acc % | train s | median s / epoch |\n|---|---|---|---|---|---|---|\n")
        for label, r in rows:
            m = r["metrics"]
            out.write(f"| {label} | {_frames(label)} | {r['parameters']:,} | {_fmt(m['clip_acc'], True)} | {_fmt(m['seq_acc'], True)} | "
                      f"{r['train_seconds']:.0f} | {_median_epoch_seconds(r):.1f} |\n")
    elif task == "seg":
        names = list(classes or [])
        out.write("| run | frames | params | mIoU % | mAcc % | " + " | ".join(names) + " | train s | median s / epoch |\n")
        out.write("|---" * (7 + len(names)) + "|\n")
        for label, r in rows:
            m = r["metrics"]
            ious = " | ".join(_fmt(v, True) for v in m.get("iou", [None] * len(names)))  # none in an old CSV
            out.write(f"| {label} | {_frames(label)} | {r['parameters']:,} | {_fmt(m['miou'], True)} | {_fmt(m['macc'], True)} | "
                      f"{ious} | {r['train_seconds']:.0f} | {_median_epoch_seconds(r):.1f} |\n")
    else:
        moving = bool(rows) and all("epe_moving" in r["metrics"] for _, r in rows)
        extra = " EPE moving m | Acc(0.1/10%) moving % | EPE static m | static offset m |" if moving else ""
        out.write("| run | frames | params | EPE m | EPE std | Acc(0.05/5%) % | Acc(0.1/10%) % | outliers >0.3 m % | "
                  f"outliers >1 m % |{extra} train s | median s / epoch |\n" + "|---" * (11 + 4 * moving) + "|\n")
        for label, r in rows:
            m = r["metrics"]
            mv = (f" {_fmt(m['epe_moving'])} | {_fmt(m['acc_relaxed_moving'], True)} | {_fmt(m['epe_static'])} | "
                  f"{_fmt(m.get('static_offset'))} |" if moving else "")
            out.write(f"| {label} | {_frames(label)} | {r['parameters']:,} | {_fmt(m['epe'])} | {_fmt(m['epe_std'])} | "
                      f"{_fmt(m['acc_strict'], True)} | {_fmt(m['acc_relaxed'], True)} | {_fmt(m['outlier@0.3'], True)} | "
                      f"{_fmt(m['outlier_1m'], True)} |{mv} {r['train_seconds']:.0f} | {_median_epoch_seconds(r):.1f} |\n")
    return out.getvalue()


def _prefilled(preset: str, out: Path, overrides: list[str], jobs: int) -> list[str]:
    """The overrides with the data cache in ``out/data-cache`` (unless they name one), after
    generating every item of the preset's data there in ``jobs`` processes."""
    from .prefill import prefill

    if not any(o.startswith("data.cache=") for o in overrides):
        overrides = [*overrides, f"data.cache={out / 'data-cache'}"]
    rc = as_run_config(resolve_config(preset=preset, overrides=overrides))
    total = int(rc.data.params.get("num_frames", rc.num_frames))
    n, secs = prefill(rc.data, total, jobs)
    print(f"== {rc.data.name}: {n} items of {total} frames ready in {rc.data.cache} ({secs:.0f} s, {jobs} processes)",
          flush=True)
    return overrides


def _frames(label: str) -> str:
    label = label.rsplit("_seed", 1)[0].replace(ICP_FLOWS, "").replace("_icptrained", "")
    return label.rsplit("_", 1)[-1].rstrip("f") if label[-1] == "f" else "-"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="meteornet reproduce synthetic", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", choices=[*GRIDS, "all"], default="all")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="the quick presets (default)")
    g.add_argument("--full", action="store_true", help="the longer presets")
    ap.add_argument("--runs", nargs="+", help="train only these runs of the grid (by label); the tables also "
                    "list the grid's other finished runs")
    ap.add_argument("--seeds", nargs="+", type=int, metavar="K",
                    help="train every run once per training seed K (folders <run>_seed<K>); the table adds the "
                    "mean and standard deviation over the seeds. Default: the preset's seed, folder <run>")
    ap.add_argument("--data", choices=("synthetic", "lidar"), default="synthetic",
                    help="synthetic: the embedded generators (default); lidar: the ray-cast LiDAR streets (seg, flow)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="--data lidar: processes that generate the items before the runs (default: the CPU count)")
    ap.add_argument("--out", help="output folder (default: runs/synthetic, or runs/lidar with --data lidar)")
    ap.add_argument("--with", dest="earlier", nargs="+", action="extend", default=[], metavar="CSV",
                    help="results CSVs of this grid written elsewhere (other machines, other --out): their rows join "
                    "the table and the spread where no run of that name is finished in OUT")
    ap.add_argument("overrides", nargs="*", help="dotted overrides applied to every run, e.g. train.epochs=2")
    args = ap.parse_intermixed_args(argv)
    if args.seeds is not None and len(set(args.seeds)) != len(args.seeds):
        ap.error(f"--seeds repeats a seed: {' '.join(map(str, args.seeds))}")
    if args.data == "lidar" and args.task == "action":
        ap.error("--data lidar has the seg and flow grids (no action sequences)")
    if args.earlier and args.task == "all":
        ap.error("--with reads the results CSV of one grid: give --task seg or --task flow (or action)")
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {args.jobs}")
    out = Path(args.out or f"runs/{args.data}") / ("full" if args.full else "quick")
    tasks = ([t for t in GRIDS if args.data == "synthetic" or t in LIDAR_PRESET] if args.task == "all" else [args.task])
    if args.runs:
        known = {label for t in tasks for label, _ in grid(t, args.data)}
        unknown = [r for r in args.runs if r not in known]
        if unknown:
            ap.error(f"unknown run(s) {', '.join(unknown)} for --task {args.task}; the runs are: {', '.join(sorted(known))}")
    for task in tasks:
        preset = (PRESET if args.data == "synthetic" else LIDAR_PRESET)[task] + ("" if args.full else "-quick")
        runs = grid(task, args.data)
        labels = [label for label, _ in runs]  # the CSVs read before any generating or training
        earlier = [row for p in args.earlier for row in read_results_csv(p, task, preset, labels)]
        join([], earlier, labels)  # a run given twice: refused at once
        extra = list(args.overrides)
        if args.data == "lidar":
            extra = _prefilled(preset, out, extra, args.jobs)
        trained: dict[str, list[tuple[str, dict]]] = {}
        t0 = time.perf_counter()
        for label, overrides in runs:
            # the baselines do not train: one row whatever the seeds
            seeded = [(label, [])] if args.seeds is None or label in BASELINES else \
                [(f"{label}_seed{k}", [f"seed={k}"]) for k in args.seeds]
            if not args.runs or label in args.runs:
                for name, seed_override in seeded:
                    print(f"== {task}: {name}", flush=True)
                    trained.setdefault(label, []).append(
                        (name, _run(task, name, [*overrides, *seed_override], preset, out, extra)))
        rows = []
        for label in labels:
            # every finished run of the grid in OUT goes in the table, read after the training above, so
            # a partial rerun never drops rows an earlier or a concurrent one wrote (another seed, another run)
            mine = dict(trained.get(label, []))
            names = [label, *sorted((p.name for p in (out / task).glob(f"{label}_seed*")), key=lambda n: (len(n), n))]
            for name in dict.fromkeys([*names, *mine]):
                if (res := mine[name] if name in mine else _finished(out / task / name)) is not None:
                    rows.append((name, res))
        rows = join(rows, earlier, labels) if earlier else rows
        taken = "".join(f"\nRows read from {src} (--with): {', '.join(n for n, r in rows if r.get('from') == src)}.\n"
                        for src in dict.fromkeys(r["from"] for _, r in rows if "from" in r))
        rc = as_run_config(resolve_config(preset=preset, overrides=extra))
        command = "" if args.data == "synthetic" else " --data lidar" + (" --full" if args.full else "")
        table = _table(task, rows, preset, class_names(rc.data.name) if task == "seg" else None, command) \
            + _seed_summary(task, rows) + taken
        atomic_write_text(out / f"{task}_table.md", table)
        atomic_write_text(out / f"{task}_results.csv", results_csv(rows, _frames, _median_epoch_seconds, preset))
        print(f"\n{table}\n({time.perf_counter() - t0:.0f} s for the {task} grid; written to {out})", flush=True)
    return 0
