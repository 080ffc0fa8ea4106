"""A run's logs: TensorBoard scalars, history.csv, progress bars and rank-0 printing."""

from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

from ..config import LogConfig
from ..utils.atomic import atomic_write_text



class Logger:
    def __init__(self, folder: Path, log: LogConfig, rank: int):
        self.folder, self.rank = folder, rank
        self.tb = None
        if rank == 0 and log.tensorboard in ("auto", True):
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(folder / "tb"))
            except ImportError:
                if log.tensorboard is True:
                    raise ImportError("log.tensorboard=true needs the tensorboard package: pip install 'meteornet[log]'") from None
        self.csv = bool(log.csv)

    def scalars(self, prefix: str, values: dict[str, float], step: int) -> None:
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{prefix}/{k}", v, step)

    def history(self, rows: list[dict]) -> None:
        if self.rank != 0 or not self.csv or not rows:
            return
        keys: list[str] = []
        for r in rows:
            keys += [k for k in r if k not in keys]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(self.folder / "history.csv", buf.getvalue())

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def show_progress(log: LogConfig, rank: int) -> bool:
    p = log.progress
    if rank != 0 or p in (False, "never"):
        return False
    return p in (True, "always") or sys.stderr.isatty()


def print_rank(rank: int, *args) -> None:
    if rank == 0:
        print(*args, flush=True)
