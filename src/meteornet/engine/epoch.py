"""One epoch of training: the steps of :func:`train_one_epoch` over the :class:`Loop` that
:func:`meteornet.engine.trainer.fit` builds, the :class:`Record` a checkpoint carries, and
Ctrl-C handling (:class:`Interrupts`)."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from ..config import RunConfig, TrainConfig
from ..tasks import Task
from .build import EpochSampler, bn_momentum, set_bn_momentum, to_device
from .run_folder import RunFolder


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the run stopped without writing a checkpoint."""


class Interrupts:
    """While training in one process: the first SIGINT asks the loop to stop after the step
    under way (and save), a second one stops at once."""

    def __init__(self, active: bool):
        self.asked, self.old, self.active = False, None, False
        import signal
        import threading

        if active and threading.current_thread() is threading.main_thread():
            self.old = signal.signal(signal.SIGINT, self._handle)
            self.active = True

    def _handle(self, signum, frame):
        if self.asked:
            raise KeyboardInterrupt
        self.asked = True
        print("\ninterrupted: saving a checkpoint after this step (Ctrl-C again to stop at once)", file=sys.stderr,
              flush=True)

    def restore(self):
        if self.active:
            import signal

            signal.signal(signal.SIGINT, self.old)
            self.active = False


@dataclass
class Process:
    """This process: its rank among ``world`` processes (DDP when ``distributed``), its device."""

    rank: int
    world: int
    distributed: bool
    device: torch.device


@dataclass
class Record:
    """The resumable record of a run (stored in every checkpoint's ``extra``)."""

    global_step: int = 0
    history: list[dict] = field(default_factory=list)
    best: float | None = None
    best_epoch: int | None = None
    running: list = field(default_factory=lambda: [0.0, 0])  # loss sum and steps of the current epoch


@dataclass
class Loop:
    """What the epochs of a run need: the network (``net``: DDP-wrapped under torchrun and / or
    compiled, ``model`` the module itself), its optimizer and schedule, the task, the loaders and
    the sampler, the run folder, and the configuration (``rc``, typed; ``config``, the dict
    written to config.yaml and the checkpoints)."""

    rc: RunConfig
    config: dict
    folder: RunFolder
    proc: Process
    model: nn.Module
    task: Task
    optimizer: torch.optim.Optimizer
    scheduler: Any
    loader: DataLoader
    sampler: EpochSampler
    steps_per_epoch: int
    net: nn.Module | None = None
    val_loader: DataLoader | None = None
    logger: Any = None
    progress: bool = False
    interrupts: Interrupts | None = None
    resumes: list = field(default_factory=list)  # every resume's changes: [{epoch, step, changes: {key: [old, new]}}]
    epoch_t0: float = 0.0  # perf_counter at the start of the epoch under way (less a resumed epoch's time)
    inputs: dict | None = None  # the training frames' points and span (meteornet.engine.extent.training_inputs)

    @property
    def train(self) -> TrainConfig:
        return self.rc.train

    def checkpoint(self, rec: Record, path: Path, epoch: int, step_in_epoch: int) -> None:
        """``path`` (last.pt or best.pt) after ``epoch`` epochs and ``step_in_epoch`` steps of the next."""
        self.folder.save(path, model=self.model, config=self.config, epoch=epoch, step=rec.global_step,
                         optimizer=self.optimizer, scheduler=self.scheduler,
                         extra={"step_in_epoch": step_in_epoch, "history": rec.history, "best": rec.best,
                                "running": rec.running, "task": self.task.state(), "world_size": self.proc.world,
                                "best_epoch": rec.best_epoch, "resumes": self.resumes, "inputs": self.inputs,
                                # a mid-epoch checkpoint carries the epoch's time so far
                                "epoch_seconds": (time.perf_counter() - self.epoch_t0) if step_in_epoch else 0.0})


def train_one_epoch(loop: Loop, rec: Record, epoch: int, skip: int) -> tuple[bool, int]:
    """Steps ``skip .. steps_per_epoch - 1`` of ``epoch`` (``skip`` > 0 when resuming mid-epoch).
    Returns ``(stopped, steps done in the epoch)``; stopped: ``train.max_steps`` reached or an
    interrupt asked for. Raises :class:`NonFiniteLossError` on a non-finite loss."""
    t, proc = loop.train, loop.proc
    model, task, optimizer = loop.model, loop.task, loop.optimizer
    last = loop.folder.last
    it = iter(loop.loader)
    bar = None
    if loop.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=loop.steps_per_epoch, initial=skip, desc=f"epoch {epoch + 1}/{t.epochs}", dynamic_ncols=True)
    stopped, k = False, skip - 1
    for k in range(skip, loop.steps_per_epoch):
        batch = to_device(next(it), proc.device)
        set_bn_momentum(model, bn_momentum(rec.global_step, t, proc.world))
        out = task.forward(loop.net, batch)
        loss = task.loss(out, batch)
        bad = (~torch.isfinite(loss.detach())).float().reshape(1)  # on the loss's device (NCCL needs CUDA tensors)
        if proc.distributed:
            torch.distributed.all_reduce(bad)
        if bad.item():
            loop.logger.close()
            kept = f"the last good checkpoint {last} is kept" if last.exists() else "no checkpoint was written yet"
            raise NonFiniteLossError(
                f"loss is {loss.item()} at epoch {epoch + 1}, step {k + 1} (global step {rec.global_step + 1}); "
                f"stopped without saving: {kept}. Lower train.lr or set train.grad_clip."
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if t.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), float(t.grad_clip))
        optimizer.step()
        loop.scheduler.step()
        rec.global_step += 1
        rec.running[0] += float(loss.detach())
        rec.running[1] += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{rec.running[0] / rec.running[1]:.4f}", lr=f"{optimizer.param_groups[0]['lr']:.2e}")
        if rec.global_step % 50 == 0:
            loop.logger.scalars("train", {"loss": float(loss.detach()), "lr": optimizer.param_groups[0]["lr"]}, rec.global_step)
        if (t.max_steps is not None and rec.global_step >= t.max_steps) or loop.interrupts.asked:
            stopped = True
        if t.checkpoint_every and rec.global_step % t.checkpoint_every == 0 and k + 1 < loop.steps_per_epoch:
            loop.checkpoint(rec, last, epoch, k + 1)
        if stopped:
            break
    if bar is not None:
        bar.close()
    return stopped, k + 1
