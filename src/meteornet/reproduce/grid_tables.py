"""The tables of ``meteornet reproduce synthetic``: one row per finished run (markdown), the
mean and sample standard deviation over the seeds of each run, and the per-epoch times."""

from __future__ import annotations

import csv
import io
import statistics
from pathlib import Path

#: the suffix of a derived row: its network (the label without it) scored with ICP's backward flows
ICP_FLOWS = "_icpflows"

SUMMARY = {"action": [("clip acc %", "clip_acc", True), ("sequence acc %", "seq_acc", True)],
           "seg": [("mIoU %", "miou", True), ("mAcc %", "macc", True)],
           "flow": [("EPE m", "epe", False), ("Acc(0.05/5%) %", "acc_strict", True),
                    ("Acc(0.1/10%) %", "acc_relaxed", True), ("outliers >0.3 m %", "outlier@0.3", True)]}


MOVING = [("EPE moving m", "epe_moving", False), ("Acc(0.1/10%) moving %", "acc_relaxed_moving", True)]


def seed_summary(task: str, rows: list[tuple[str, dict]]) -> str:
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


def median_epoch_seconds(res: dict) -> float:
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


def table(task: str, rows: list[tuple[str, dict]], preset: str, classes: list[str] | None = None, command: str = "") -> str:
    out = io.StringIO()
    out.write(f"Test split of `{preset}` (commands: `meteornet reproduce synthetic --task {task}{command}`).\n\n")
    if task == "action":
        out.write("| run | frames | params | clip acc % | sequence acc % | train s | median s / epoch |\n|---|---|---|---|---|---|---|\n")
        for label, r in rows:
            m = r["metrics"]
            out.write(f"| {label} | {frames(label)} | {r['parameters']:,} | {_fmt(m['clip_acc'], True)} | {_fmt(m['seq_acc'], True)} | "
                      f"{r['train_seconds']:.0f} | {median_epoch_seconds(r):.1f} |\n")
    elif task == "seg":
        names = list(classes or [])
        out.write("| run | frames | params | mIoU % | mAcc % | " + " | ".join(names) + " | train s | median s / epoch |\n")
        out.write("|---" * (7 + len(names)) + "|\n")
        for label, r in rows:
            m = r["metrics"]
            ious = " | ".join(_fmt(v, True) for v in m.get("iou", [None] * len(names)))  # none in an old CSV
            out.write(f"| {label} | {frames(label)} | {r['parameters']:,} | {_fmt(m['miou'], True)} | {_fmt(m['macc'], True)} | "
                      f"{ious} | {r['train_seconds']:.0f} | {median_epoch_seconds(r):.1f} |\n")
    else:
        moving = bool(rows) and all("epe_moving" in r["metrics"] for _, r in rows)
        extra = " EPE moving m | Acc(0.1/10%) moving % | EPE static m | static offset m |" if moving else ""
        out.write("| run | frames | params | EPE m | EPE std | Acc(0.05/5%) % | Acc(0.1/10%) % | outliers >0.3 m % | "
                  f"outliers >1 m % |{extra} train s | median s / epoch |\n" + "|---" * (11 + 4 * moving) + "|\n")
        for label, r in rows:
            m = r["metrics"]
            mv = (f" {_fmt(m['epe_moving'])} | {_fmt(m['acc_relaxed_moving'], True)} | {_fmt(m['epe_static'])} | "
                  f"{_fmt(m.get('static_offset'))} |" if moving else "")
            out.write(f"| {label} | {frames(label)} | {r['parameters']:,} | {_fmt(m['epe'])} | {_fmt(m['epe_std'])} | "
                      f"{_fmt(m['acc_strict'], True)} | {_fmt(m['acc_relaxed'], True)} | {_fmt(m['outlier@0.3'], True)} | "
                      f"{_fmt(m['outlier_1m'], True)} |{mv} {r['train_seconds']:.0f} | {median_epoch_seconds(r):.1f} |\n")
    return out.getvalue()


def frames(label: str) -> str:
    label = label.rsplit("_seed", 1)[0].replace(ICP_FLOWS, "").replace("_icptrained", "")
    return label.rsplit("_", 1)[-1].rstrip("f") if label[-1] == "f" else "-"
