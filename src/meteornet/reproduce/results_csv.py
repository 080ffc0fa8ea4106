"""The results CSV of ``meteornet reproduce synthetic`` written and read back.

``OUT/<task>_results.csv`` has one line per run: run, frames, parameters, train_seconds,
seconds_per_epoch, median_seconds_per_epoch (of the run's history.csv), then every test metric in
its own column: ``metric_<name>`` for a number, ``metric_<name>[<i>]`` for each entry of a
per-class list (seg's ``iou`` and ``acc``), and the preset the grid ran (``preset``).

``reproduce synthetic --with CSV`` reads such files back, so that seeds trained on other
machines or into other output folders join one table and one mean +- spread: a row of a CSV
goes in where no run of that name is finished in the output folder (a finished run there is
the newer result), in the grid's order.
"""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

_LIST = re.compile(r"^metric_(.+)\[(\d+)\]$")
_NUMBERS = ("parameters", "train_seconds", "seconds_per_epoch")
MEDIAN = "median_seconds_per_epoch"
#: the metrics each task's table shows: a CSV without them cannot give its rows
NEEDED = {"action": ("clip_acc", "seq_acc"), "seg": ("miou", "macc"),
          "flow": ("epe", "epe_std", "acc_strict", "acc_relaxed", "outlier@0.3", "outlier_1m")}


def results_csv(rows: list[tuple[str, dict]], frames, median, preset: str) -> str:
    """The CSV text of ``rows`` (label, results) of the grid of ``preset``; ``frames(label)``
    gives a run's frame count, ``median(results)`` its median seconds per epoch."""
    cols: list[tuple[str, int | None]] = []  # (metric, entry of its per-class list or None)
    for _, r in rows:
        for k, v in r["metrics"].items():
            mine = [(k, i) for i in range(len(v))] if isinstance(v, list) else \
                [(k, None)] if isinstance(v, (int, float)) else []
            cols += [c for c in mine if c not in cols]

    def cell(m: dict, k: str, i: int | None) -> str:
        v = m.get(k)
        if i is not None:
            v = v[i] if isinstance(v, list) and i < len(v) else None
        return "" if v is None else repr(float(v))

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["run", "frames", *_NUMBERS, MEDIAN, *(f"metric_{k}" if i is None else f"metric_{k}[{i}]" for k, i in cols),
                "preset"])
    for label, r in rows:
        w.writerow([label, frames(label), *(r[k] for k in _NUMBERS), median(r),
                    *(cell(r["metrics"], k, i) for k, i in cols), preset])
    return buf.getvalue()


def read_results_csv(path: str | Path, task: str, preset: str, labels: list[str]) -> list[tuple[str, dict]]:
    """The rows of a results CSV of ``task``'s grid on ``preset`` whose runs are ``labels`` (or
    their ``_seed<k>`` folders), as (label, results) with the results.json keys the table uses.
    Refuses, naming the file and what is wrong, a file of another grid or preset, a missing
    column or a value that is not a number."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--with {path}: no such file")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        head = reader.fieldnames or []
        lines = list(reader)
    missing = [c for c in ("run", *_NUMBERS, *(f"metric_{k}" for k in NEEDED[task])) if c not in head]
    if missing:
        raise ValueError(f"--with {path}: not a results CSV of the {task} grid (no column {', '.join(missing)})")
    rows = []
    for n, line in enumerate(lines, start=2):
        label = line["run"]
        if preset and line.get("preset") and line["preset"] != preset:
            raise ValueError(f"--with {path}, line {n}: run {label} is of preset {line['preset']}, this grid's is {preset}")
        base = re.sub(r"_seed\d+$", "", label)
        if base not in labels:
            raise ValueError(f"--with {path}, line {n}: {label!r} is no run of the {task} grid ({', '.join(labels)})")
        metrics: dict = {}
        lists: dict[str, dict[int, float]] = {}
        try:
            res = {k: float(line[k]) for k in _NUMBERS}
            if line.get(MEDIAN):
                res[MEDIAN] = float(line[MEDIAN])
            for col, cell in line.items():
                if col is None or not col.startswith("metric_") or cell in ("", None):
                    continue
                m = _LIST.match(col)
                if m:
                    lists.setdefault(m.group(1), {})[int(m.group(2))] = float(cell)
                else:
                    metrics[col[len("metric_"):]] = float(cell)
        except ValueError as e:
            raise ValueError(f"--with {path}, line {n} ({label}): {e}") from None
        for k, d in lists.items():
            metrics[k] = [d.get(i, math.nan) for i in range(max(d) + 1)]
        res["parameters"] = int(res["parameters"])
        rows.append((label, {**res, "metrics": metrics, "from": str(path)}))
    return rows


def join(rows: list[tuple[str, dict]], earlier: list[tuple[str, dict]], labels: list[str]) -> list[tuple[str, dict]]:
    """``rows`` (this output folder's) with the ``earlier`` rows of names not among them, in the
    grid's order (``labels``), then by seed. Two earlier rows of one name are refused."""
    have = {name for name, _ in rows}
    seen: dict[str, str] = {}
    extra = []
    for name, r in earlier:
        if name in seen:
            raise ValueError(f"run {name} is in both {seen[name]} and {r['from']}: give it once")
        seen[name] = r["from"]
        if name not in have:
            extra.append((name, r))

    def key(item: tuple[str, dict]) -> tuple[int, int]:
        m = re.match(r"^(.*?)(?:_seed(\d+))?$", item[0])
        return labels.index(m.group(1)), int(m.group(2) or -1)

    return sorted([*rows, *extra], key=key)
