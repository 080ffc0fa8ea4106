"""A run's logs: TensorBoard scalars, progress bars and rank-0 printing (history.csv is the run
folder's: :meth:`meteornet.engine.run_folder.RunFolder.write_history`)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..config import LogConfig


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

    def scalars(self, prefix: str, values: dict[str, float], step: int) -> None:
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{prefix}/{k}", v, step)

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
