"""``meteornet reproduce toy``: the paper's "grids versus point clouds" table (Sec. 4).

For every seed: generate the toy particle splits (2000 / 200, balanced), train
MeteorNet-toy once and FaF-toy and MinkNet-toy at every grid size with the same protocol
(Adam, cross-entropy, batch 32, no augmentation), then report the final training and
validation accuracy (%, evaluated in eval mode on the whole split). Prints our table
beside the paper's and writes ``toy_results.csv`` (one row per run), ``toy_table.md``
(means over seeds) and ``toy_config.json`` to the output folder, atomically. Every
finished job is written at once to ``OUT/jobs/`` (with the configuration it ran under), so
an interrupted job loses only the job under way and a rerun with the same configuration
skips the finished ones; each job reports its progress every few epochs.
"""

from __future__ import annotations

import csv
import io
import json
import statistics
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from ..data.generated.toy import ToyParticles, toy_splits
from ..models import create_model
from . import options

GRIDS = (0.05, 0.1, 0.5, 1.0, 5.0, 10.0)
#: the paper's Table (train %, val %); None = "N/A" (resources not enough)
PAPER = {
    "meteornet_toy": {None: (100.0, 100.0)},
    "faf_toy": {0.05: None, 0.1: None, 0.5: (91.05, 79.00), 1.0: (84.20, 78.50), 5.0: (61.15, 63.50), 10.0: (59.65, 60.00)},
    "minknet_toy": {0.05: (76.41, 75.00), 0.1: (76.16, 75.50), 0.5: (89.31, 87.50), 1.0: (79.73, 82.00), 5.0: (59.87, 61.00), 10.0: (51.41, 53.00)},
}
LR = {"meteornet_toy": 1e-2, "minknet_toy": 1e-2, "faf_toy": 1e-3}
#: models trained on one thread: FaF-toy's sparse evaluation accumulates into shared rows, whose
#: float sums come out in another order from run to run on two threads (measured: train 61.20 vs
#: 60.55 %, grid 10); on one thread it repeats exactly, and its small ops run faster (16 vs 38 s)
ONE_THREAD = ("faf_toy",)


@dataclass
class ToyConfig:
    seeds: tuple[int, ...] = (0,)
    epochs: int = 20
    batch_size: int = 32
    grids: tuple[float, ...] = GRIDS
    num_train: int = 2000
    num_val: int = 200
    #: stop early once the training accuracy (%) reaches this, checked after every epoch
    #: (None: always ``epochs`` epochs, as the table runs)
    until: float | None = None


def accuracy(model: torch.nn.Module, data: ToyParticles, batch: int = 500) -> float:
    model.eval()
    hits = 0
    with torch.no_grad():
        for i in range(0, len(data), batch):
            hits += int((model(data.points[i : i + batch]).argmax(1) == data.labels[i : i + batch]).sum())
    return 100.0 * hits / len(data)


def train_one(name: str, grid: float | None, train: ToyParticles, val: ToyParticles, cfg: ToyConfig, seed: int,
              log=None, on_epoch=None) -> dict:
    """Train and score one model (``ONE_THREAD`` models on one torch thread, then the
    caller's thread count is restored). ``on_epoch(epoch, loss)`` after every epoch (a
    progress bar); ``log`` gets a line every quarter of the epochs otherwise."""
    if name in ONE_THREAD:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return _train_one(name, grid, train, val, cfg, seed, log, on_epoch)
        finally:
            torch.set_num_threads(threads)
    return _train_one(name, grid, train, val, cfg, seed, log, on_epoch)


def _train_one(name: str, grid: float | None, train: ToyParticles, val: ToyParticles, cfg: ToyConfig, seed: int,
               log=None, on_epoch=None) -> dict:
    torch.manual_seed(seed)
    model = create_model(name, **({} if grid is None else {"grid": grid}))
    opt = torch.optim.Adam(model.parameters(), lr=LR[name])
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    every = max(1, cfg.epochs // 4)
    for epoch in range(cfg.epochs):
        if log is not None and on_epoch is None and epoch and epoch % every == 0:
            log(f"  {name} grid {grid or '-'}: epoch {epoch}/{cfg.epochs} ({time.perf_counter() - t0:.0f} s)")
        model.train()
        order = torch.randperm(len(train), generator=gen)
        total, steps = 0.0, 0
        for i in range(0, len(train), cfg.batch_size):
            idx = order[i : i + cfg.batch_size]
            loss = F.cross_entropy(model(train.points[idx]), train.labels[idx])
            if not torch.isfinite(loss):
                raise FloatingPointError(f"{name} (grid {grid}, seed {seed}): loss became {loss.item()}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total, steps = total + loss.item(), steps + 1
        if on_epoch is not None:
            on_epoch(epoch + 1, total / max(steps, 1))
        if cfg.until is not None and accuracy(model, train) >= cfg.until:
            break
    seconds = time.perf_counter() - t0
    return {
        "model": name,
        "grid": "" if grid is None else grid,
        "seed": seed,
        "train_acc": round(accuracy(model, train), 2),
        "val_acc": round(accuracy(model, val), 2),
        "seconds": round(seconds, 1),
        "parameters": sum(p.numel() for p in model.parameters()),
    }


def _job_key(cfg: ToyConfig, name: str, grid: float | None, seed: int) -> dict:
    """What a finished job's result depends on (a result is reused only under the same)."""
    from .. import __version__

    return {"model": name, "grid": grid, "seed": seed, "epochs": cfg.epochs, "batch_size": cfg.batch_size,
            "num_train": cfg.num_train, "num_val": cfg.num_val, "lr": LR[name], "meteornet": __version__}


class _Bars:
    """tqdm bars: the jobs of the whole table (with its ETA) and the epochs of the job under way."""

    def __init__(self, total: int):
        from tqdm.auto import tqdm

        self._tqdm = tqdm
        self.jobs = tqdm(total=total, desc="toy table", unit="run", position=0, dynamic_ncols=True)
        self.epochs = None

    def start(self, desc: str, epochs: int) -> None:
        self.epochs = self._tqdm(total=epochs, desc=f"  {desc}", unit="epoch", position=1, leave=False, dynamic_ncols=True)

    def epoch(self, n: int, loss: float) -> None:
        self.epochs.update(n - self.epochs.n)
        self.epochs.set_postfix(loss=f"{loss:.3f}")

    def done(self) -> None:
        if self.epochs is not None:
            self.epochs.close()
            self.epochs = None
        self.jobs.update(1)

    def write(self, msg: str) -> None:
        self._tqdm.write(msg)

    def close(self) -> None:
        if self.epochs is not None:
            self.epochs.close()
        self.jobs.close()


def run(cfg: ToyConfig, log=print, out: Path | None = None, progress: bool = False) -> list[dict]:
    """Every job of the table (``cfg.seeds`` x the models and grids); a job finished before
    under the same settings (its file in ``out/jobs``) is read, not trained again.
    ``progress``: tqdm bars (the table's jobs with an ETA, the epochs of the job under way),
    with the result lines printed above them."""
    n_jobs = len(cfg.seeds) * (1 + 2 * len(cfg.grids))
    bars = _Bars(n_jobs) if progress else None
    if bars is not None:
        log = bars.write
    try:
        return _run(cfg, log, out, bars)
    finally:
        if bars is not None:
            bars.close()


def _run(cfg: ToyConfig, log, out: Path | None, bars) -> list[dict]:
    rows = []
    for seed in cfg.seeds:
        train, val = toy_splits(seed, cfg.num_train, cfg.num_val)
        jobs = [("meteornet_toy", None)] + [(n, g) for n in ("faf_toy", "minknet_toy") for g in cfg.grids]
        for name, grid in jobs:
            key = _job_key(cfg, name, grid, seed)
            path = None if out is None else out / "jobs" / f"{name}_grid{grid or '-'}_seed{seed}.json"
            row = None
            if path is not None and path.exists():
                done = json.loads(path.read_text())
                if done.get("key") == key:
                    row = done["row"]
                    log(f"seed {seed} {name:14s} grid {grid or '-'!s:5s} finished before: train {row['train_acc']:6.2f} "
                        f"val {row['val_acc']:6.2f}")
            if row is None:
                if bars is None:
                    log(f"seed {seed} {name:14s} grid {grid or '-'!s:5s} training {cfg.epochs} epochs ...")
                else:
                    bars.start(f"seed {seed} {name} grid {grid or '-'}", cfg.epochs)
                row = train_one(name, grid, train, val, cfg, seed, log, None if bars is None else bars.epoch)
                if path is not None:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    _write_atomic(path, json.dumps({"key": key, "row": row}, indent=2) + "\n")
                log(f"seed {seed} {name:14s} grid {grid or '-'!s:5s} train {row['train_acc']:6.2f} "
                    f"val {row['val_acc']:6.2f} ({row['seconds']:.1f} s)")
            if bars is not None:
                bars.done()
            rows.append(row)
    return rows


def _fmt(pair) -> str:
    return "N/A" if pair is None else f"{pair[0]:.2f}, {pair[1]:.2f}"


def table(rows: list[dict], grids: tuple[float, ...]) -> str:
    """Markdown: ours (mean over seeds, train, val) beside the paper's, per grid size."""

    def ours(name: str, grid) -> str:
        sel = [r for r in rows if r["model"] == name and (grid is None or r["grid"] == grid)]
        if not sel:
            return "-"
        tr = statistics.mean(r["train_acc"] for r in sel)
        va = statistics.mean(r["val_acc"] for r in sel)
        spread = ""
        if len(sel) > 1:
            spread = f" (val {min(r['val_acc'] for r in sel):.1f}-{max(r['val_acc'] for r in sel):.1f})"
        return f"{tr:.2f}, {va:.2f}{spread}"

    seeds = sorted({r["seed"] for r in rows})
    lines = [
        f"Accuracy % as \"train, val\"; ours are means over seeds {seeds}.",
        "",
        "| grid size | FaF-toy (ours) | FaF-toy (paper) | MinkNet-toy (ours) | MinkNet-toy (paper) | MeteorNet-toy (ours) | MeteorNet-toy (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    met = ours("meteornet_toy", None)
    for g in grids:
        lines.append(
            f"| {g:g} | {ours('faf_toy', g)} | {_fmt(PAPER['faf_toy'].get(g))} | {ours('minknet_toy', g)} | "
            f"{_fmt(PAPER['minknet_toy'].get(g))} | {met} | 100.00, 100.00 |"
        )
    return "\n".join(lines)


def _write_atomic(path: Path, text: str) -> None:
    from ..utils.atomic import atomic_write_text

    atomic_write_text(path, text)


def save(rows: list[dict], cfg: ToyConfig, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    _write_atomic(out / "toy_results.csv", buf.getvalue())
    _write_atomic(out / "toy_table.md", table(rows, cfg.grids) + "\n")
    _write_atomic(out / "toy_config.json", json.dumps(asdict(cfg), indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = options.parser("toy")
    args = ap.parse_args(argv)
    cfg = ToyConfig(seeds=(0, 1, 2), epochs=40) if args.full else ToyConfig()
    if args.seeds:
        cfg.seeds = tuple(int(s) for s in args.seeds.split(","))
    if args.epochs:
        cfg.epochs = args.epochs
    if args.grids:
        cfg.grids = tuple(float(g) for g in args.grids.split(","))
    t0 = time.perf_counter()
    bars = args.progress == "always" or (args.progress == "auto" and sys.stderr.isatty())
    rows = run(cfg, log=lambda m: print(m, flush=True), out=Path(args.out), progress=bars)
    print()
    print(table(rows, cfg.grids))
    save(rows, cfg, Path(args.out))
    print(f"\n{len(rows)} runs in {time.perf_counter() - t0:.0f} s; wrote {args.out}/toy_table.md, toy_results.csv, toy_config.json")
    return 0
