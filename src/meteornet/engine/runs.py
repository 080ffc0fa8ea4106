"""What the run folders under a folder hold (``meteornet runs``): read from their small files
(config.yaml, history.csv, results.json) and their lock; checkpoints are not read."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

from ..tasks import Classification, SceneFlow, Segmentation
from .run_lock import holder


def run_status(folder: str | os.PathLike) -> dict[str, Any] | None:
    """What a run folder holds, from its small files (config.yaml, history.csv, results.json and
    the lock; checkpoints are not read): None when ``folder`` is not a run folder."""
    import yaml

    folder = Path(folder)
    cfg_file = folder / "config.yaml"
    if not cfg_file.is_file():
        return None
    try:
        cfg = yaml.safe_load(cfg_file.read_text()) or {}
    except (OSError, yaml.YAMLError):
        cfg = {}
    rows: list[dict[str, str]] = []
    if (folder / "history.csv").is_file():
        try:
            with open(folder / "history.csv", newline="") as f:
                rows = list(csv.DictReader(f))
        except (OSError, csv.Error):
            rows = []
    epochs = (cfg.get("train") or {}).get("epochs")
    task = cfg.get("task")
    kind = {c.name: c for c in (Classification, Segmentation, SceneFlow)}.get(task)
    main = f"val_{kind.main_metric}" if kind is not None else None
    vals = [float(r[main]) for r in rows if main and r.get(main) not in (None, "")]
    best = (max(vals) if kind.higher_is_better else min(vals)) if vals else None
    results = None
    if (folder / "results.json").is_file():
        try:
            results = json.loads((folder / "results.json").read_text())
        except (OSError, ValueError):
            results = None
    who = holder(folder)
    if who is not None:
        status = "running"
    elif results is not None and (epochs is None or len(rows) >= int(epochs) or results.get("epochs_done") == len(rows)):
        status = "finished"
    elif (folder / "last.pt").is_file():
        status = "interrupted"
    else:
        status = "not started"
    return {"folder": str(folder), "name": cfg.get("name"), "task": task, "model": (cfg.get("model") or {}).get("name"),
            "epochs_done": len(rows), "epochs": epochs, "best_metric": (main[4:] if main else None), "best": best,
            "status": status, "holder": who}


def find_runs(root: str | os.PathLike) -> list[dict[str, Any]]:
    """Every run folder at or below ``root`` (depth up to 3), by path."""
    root = Path(root)
    found = []
    for cfg in sorted({*root.glob("config.yaml"), *root.glob("*/config.yaml"), *root.glob("*/*/config.yaml"),
                       *root.glob("*/*/*/config.yaml")}):
        s = run_status(cfg.parent)
        if s is not None:
            found.append(s)
    return found
