"""fit / evaluate: the training loop, task-agnostic (a :class:`meteornet.tasks.Task` says
what goes into the model, the loss and the metrics).

A run folder holds ``config.yaml`` (the resolved configuration), ``last.pt`` (written at
every epoch end and every ``train.checkpoint_every`` steps), ``best.pt`` (best validation
``task.main_metric``), ``history.csv`` (one row per epoch), ``results.json`` (test metrics
at the end), and ``tb/`` (TensorBoard) when available. Every file is written atomically.

Exact resume: the shuffling of epoch ``e`` is a function of ``(seed, e)``, augmentation a
function of ``(seed, e, index)``, and the checkpoint holds the model, optimizer, scheduler,
RNG states and the position within the epoch; ``fit(resume=True)`` skips the batches
already done, so a killed run ends with the weights of an uninterrupted one (CPU,
``train.deterministic``; under DDP a resumed run continues with rank 0's RNG state on every
rank, which only changes dropout masks). Several processes: under ``torchrun`` the loop uses DDP (gloo on
CPU, NCCL on CUDA) and a :class:`torch.utils.data.DistributedSampler`; with
``train.sync_bn`` (default: on) BatchNorm statistics are taken over all processes
(:mod:`meteornet.nn.sync_bn`, which also runs on CPU), so N processes with batch b train
as one process with batch N * b.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from ..config import RunConfig, TrainConfig, run_dir, to_yaml
from ..data.registry import EpochItems, build_dataset
from ..data.transforms import Augment
from ..models import count_parameters
from ..tasks import Task, build_task
from ..utils.atomic import atomic_write_text
from .checkpoint import load_checkpoint, load_weights, save_checkpoint, set_rng_state
from .evaluate import evaluate, format_metric, scalar_metrics, validate
from .logs import Logger, print_rank, show_progress
from .run_folder import RunLock, check_folder, file_stamp, finished_results, read_resume, restore_best


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the run stopped without writing a checkpoint."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) during training: the run finished its step, wrote a resumable
    ``last.pt`` and stopped; ``str()`` says how to resume."""


class _Interrupts:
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


def plain(x: Any) -> Any:
    """Tuples -> lists, tensors -> lists/numbers, recursively (for YAML / JSON / checkpoints)."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, torch.Tensor):
        return x.tolist()
    return x


# building: see build.py (re-exported here for the callers that import it from this module)
from .build import (  # noqa: E402
    EpochSampler,
    bn_momentum,
    build_model,
    check_eval_split,
    check_flow_reference,
    has_split,
    lr_factor,
    make_loader,
    resolve_device,
    set_bn_momentum,
    to_device,
)


# ----------------------------------------------------------------------------- fit


def _dist() -> tuple[int, int, bool]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size(), True
    return 0, 1, False


def _better(task: Task, new: float, old: float | None) -> bool:
    if old is None or (isinstance(old, float) and math.isnan(old)):
        return not math.isnan(new)
    return new > old if task.higher_is_better else new < old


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
    """What an epoch of training needs: the network (``net``: DDP-wrapped under torchrun),
    its optimizer and schedule, the task, the loader and its sampler."""

    config: RunConfig
    train: TrainConfig  # config.train
    model: nn.Module
    net: nn.Module
    task: Task
    optimizer: torch.optim.Optimizer
    scheduler: Any
    loader: DataLoader
    sampler: EpochSampler
    device: torch.device
    world: int
    distributed: bool
    logger: Any
    last: Path
    steps_per_epoch: int
    progress: bool
    interrupts: Any
    checkpoint: Any = None  # checkpoint(path, epoch, step_in_epoch)


def train_one_epoch(loop: Loop, rec: Record, epoch: int, skip: int) -> tuple[bool, int]:
    """Steps ``skip .. steps_per_epoch - 1`` of ``epoch`` (``skip`` > 0 when resuming mid-epoch).
    Returns ``(stopped, steps done in the epoch)``; stopped: ``train.max_steps`` reached or an
    interrupt asked for. Raises :class:`NonFiniteLossError` on a non-finite loss."""
    t = loop.train
    model, task, optimizer = loop.model, loop.task, loop.optimizer
    it = iter(loop.loader)
    bar = None
    if loop.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=loop.steps_per_epoch, initial=skip, desc=f"epoch {epoch + 1}/{t.epochs}", dynamic_ncols=True)
    stopped, k = False, skip - 1
    for k in range(skip, loop.steps_per_epoch):
        batch = to_device(next(it), loop.device)
        set_bn_momentum(model, bn_momentum(rec.global_step, loop.train, loop.world))
        out = task.forward(loop.net, batch)
        loss = task.loss(out, batch)
        bad = (~torch.isfinite(loss.detach())).float().reshape(1)  # on the loss's device (NCCL needs CUDA tensors)
        if loop.distributed:
            torch.distributed.all_reduce(bad)
        if bad.item():
            loop.logger.close()
            kept = f"the last good checkpoint {loop.last} is kept" if loop.last.exists() else "no checkpoint was written yet"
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
            loop.checkpoint(loop.last, epoch, k + 1)
        if stopped:
            break
    if bar is not None:
        bar.close()
    return stopped, k + 1


def fit(config: dict, *, resume: bool = False, out_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Train as ``config`` says (see :mod:`meteornet.config`); return the final results
    (also written to ``results.json``). ``resume=True`` continues from ``last.pt`` of the
    run folder, which must have been written for the same task, model and data.
    ``train.threads`` and ``train.deterministic`` apply for the run only: torch's thread
    count and deterministic mode are restored when it returns or fails."""
    threads = torch.get_num_threads()
    det, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    lock = RunLock(Path(out_dir) if out_dir is not None else run_dir(config))
    try:
        return _fit(config, resume=resume, lock=lock)
    finally:
        lock.release()
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(det, warn_only=warn_only)


def _fit(config: dict, *, resume: bool, lock: RunLock) -> dict[str, Any]:
    rank, world, distributed = _dist()
    folder = lock.folder
    rc = RunConfig.from_dict(config)  # the typed view of the run's configuration, made once per run
    t = rc.train
    if t.threads:
        torch.set_num_threads(int(t.threads))
    if t.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    device = resolve_device(t.device)
    if distributed and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        torch.cuda.set_device(device)
    seed = int(rc.seed)
    torch.manual_seed(seed)
    last, best_path = folder / "last.pt", folder / "best.pt"
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"the run folder {folder} is a file; choose another --out (out_dir)")
    check_eval_split(rc)
    if rank == 0:
        check_folder(folder, resume)

    # nothing is written before the model and the data are built and every check has passed:
    # a refused run leaves no folder, a refused --resume leaves the folder as it was
    T = rc.num_frames
    task = build_task(rc)
    model = build_model(rc).to(device)
    if distributed and t.sync_bn:  # before the optimizer takes the parameters
        from ..nn.sync_bn import convert_batchnorm

        convert_batchnorm(model)
    train_raw = build_dataset(rc.data, "train", T)
    train_set = EpochItems(train_raw, Augment.from_config(rc.data.augment), seed, rc.data.resample)
    val_set = build_dataset(rc.data, "val", T) if has_split(rc.data, "val") else None
    for ds in (train_raw, val_set):
        if ds is not None:
            check_flow_reference(model, ds)
    sampler = EpochSampler(train_set, world, rank, shuffle=True, seed=seed, drop_last=True)
    bs = t.batch_size
    loader = make_loader(train_set, bs, sampler, t.num_workers, drop_last=True)
    if len(sampler) < bs:
        raise ValueError(f"train.batch_size={bs} exceeds the {len(sampler)} training samples per process")
    steps_per_epoch = len(sampler) // bs
    state: dict[str, Any] | None = None
    if resume:  # every check of the checkpoint before anything is written
        state, changes, stamp = read_resume(last, config, device, world)
        done = finished_results(folder, state, rc)
        if done is not None:
            print_rank(rank, f"{folder} has finished its {state['epoch']} epoch(s): nothing to train, nothing rewritten "
                         "(raise train.epochs to train on)")
            return done
    if rank == 0:
        lock.acquire()  # held until fit returns; a second run, or a resume of a running one, stops here
        check_folder(folder, resume, locked=True)  # again, under the lock
        if resume and file_stamp(last) != stamp:  # another run wrote it between the checks and the lock
            state, changes, stamp = read_resume(last, config, device, world)
        if not resume:
            atomic_write_text(folder / "config.yaml", to_yaml(plain(config)))
    optimizer = torch.optim.Adam(model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, t, world))

    start_epoch, start_step = 0, 0
    rec = Record()
    resumes: list[dict] = []  # the configuration changes of every resume: [{epoch, step, changes: {key: [old, new]}}]
    carried_seconds = 0.0  # a resumed epoch's time before the interruption
    if state is not None:
        load_weights(model, state, last)
        ex = state["extra"]
        resumes = list(ex.get("resumes", []))
        if changes:
            resumes.append({"epoch": state["epoch"], "step": state["step"],
                            "changes": {k: [plain(a), plain(b)] for k, (a, b) in changes.items()}})
            print_rank(rank, f"resuming with changes from epoch {state['epoch'] + 1}: "
                         + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changes.items()))
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, start_step = state["epoch"], ex["step_in_epoch"]
        rec = Record(state["step"], ex["history"], ex["best"], ex.get("best_epoch"), ex["running"])
        carried_seconds = float(ex.get("epoch_seconds", 0.0))
        if rank == 0 and rec.best_epoch is not None and rec.best_epoch == state["epoch"] and start_step == 0:
            restore_best(last, best_path, rec.best_epoch)
        task.load_state(ex["task"])
        set_rng_state(state["rng"])
        if rank == 0:
            atomic_write_text(folder / "config.yaml", to_yaml(plain(config)))  # the checks passed
        print_rank(rank, f"resuming {folder} after {start_epoch} finished epoch(s), at step {start_step} of epoch "
                     f"{start_epoch + 1}")
    else:
        if t.init_from:
            load_checkpoint(t.init_from, model=model, map_location=device)  # weights only; shapes must fit
            print_rank(rank, f"initialised from {t.init_from}")
        task.setup(model, train_raw, rc)
        torch.manual_seed(seed + rank)  # dropout etc. differ per process; the weights are broadcast by DDP

    net: nn.Module = model
    if distributed:
        net = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    if t.compile:  # the training forward and backward through Inductor (validation and checkpoints use the module)
        net = torch.compile(net, fullgraph=not distributed)
    eval_bs = rc.eval.batch_size or bs
    val_loader = make_loader(val_set, eval_bs) if val_set is not None else None
    logger = Logger(folder, rc.log, rank)
    if resume and rec.history:
        logger.history(rec.history)  # a kill after last.pt but before history.csv: the record is last.pt's
    progress = show_progress(rc.log, rank)
    print_rank(rank, f"{rc.model['name']}: {count_parameters(model):,} parameters; {len(train_raw)} training samples, "
                 f"{steps_per_epoch} steps per epoch x {t.epochs} epochs; device {device}, {world} process(es)")

    epoch_t0 = [0.0]

    def checkpoint(path: Path, epoch: int, step_in_epoch: int) -> None:
        if rank == 0:
            save_checkpoint(path, model=model, config=plain(config), epoch=epoch, step=rec.global_step, optimizer=optimizer,
                            scheduler=scheduler, extra={"step_in_epoch": step_in_epoch, "history": rec.history,
                                                        "best": rec.best, "running": rec.running, "task": task.state(),
                                                        "world_size": world, "best_epoch": rec.best_epoch,
                                                        "resumes": resumes,
                                                        # a mid-epoch checkpoint carries the epoch's time so far
                                                        "epoch_seconds": (time.perf_counter() - epoch_t0[0]) if step_in_epoch else 0.0})

    interrupts = _Interrupts(active=not distributed)
    loop = Loop(rc, t, model, net, task, optimizer, scheduler, loader, sampler, device, world, distributed, logger, last,
                steps_per_epoch, progress, interrupts, checkpoint)
    try:
        for epoch in range(start_epoch, t.epochs):
            sampler.set_epoch(epoch)
            skip = start_step if epoch == start_epoch else 0
            sampler.start = skip * bs
            if skip == 0:
                rec.running = [0.0, 0]
            net.train()
            epoch_t0[0] = time.perf_counter() - (carried_seconds if epoch == start_epoch and skip else 0.0)
            stopped, done = train_one_epoch(loop, rec, epoch, skip)
            if stopped and done < steps_per_epoch:
                checkpoint(last, epoch, done)
                break
            seconds = time.perf_counter() - epoch_t0[0]
            row: dict[str, Any] = {"epoch": epoch + 1, "step": rec.global_step,
                                   "train_loss": rec.running[0] / max(rec.running[1], 1),
                                   "lr": optimizer.param_groups[0]["lr"], "seconds": round(seconds, 3)}
            is_best = False
            if val_loader is not None and ((epoch + 1) % t.eval_every == 0 or epoch + 1 == t.epochs):
                metrics = validate(model, task, val_loader, device)
                row.update({f"val_{k}": v for k, v in metrics.items()})
                logger.scalars("val", metrics, rec.global_step)
                if _better(task, metrics[task.main_metric], rec.best):
                    rec.best, is_best = metrics[task.main_metric], True
            logger.scalars("epoch", {"train_loss": row["train_loss"], "seconds": seconds}, rec.global_step)
            rec.history.append(row)
            if is_best or val_loader is None:
                rec.best_epoch = epoch + 1
            # last.pt is the record a resume starts from; best.pt and history.csv follow it and are
            # rebuilt from it on resume when a kill came between the writes (best.pt of the record's
            # own epoch is a copy of last.pt; history.csv is its history)
            checkpoint(last, epoch + 1, 0)
            if is_best or (val_loader is None and rank == 0):
                checkpoint(best_path, epoch + 1, 0)
            logger.history(rec.history)
            msg = f"epoch {epoch + 1}/{t.epochs}: loss {row['train_loss']:.4f}, {seconds:.1f} s"
            if val_loader is not None and f"val_{task.main_metric}" in row:
                msg += f", val {task.main_metric} {row[f'val_{task.main_metric}']:.4f}" + (" (best)" if is_best else "")
            print_rank(rank, msg)
            if stopped:
                break
    finally:
        interrupts.restore()
    logger.close()
    if interrupts.asked:
        raise TrainingInterrupted(f"interrupted at step {rec.global_step} ({len(rec.history)} epoch(s) finished); {last} is "
                                  "saved: continue with the same command and --resume")

    history = rec.history
    results: dict[str, Any] = {"run": str(folder), "epochs_done": len(history), "steps": rec.global_step,
                               "parameters": count_parameters(model),
                               "train_seconds": round(sum(r["seconds"] for r in history), 3),
                               "seconds_per_epoch": round(sum(r["seconds"] for r in history) / max(len(history), 1), 3)}
    if resumes:
        results["resumes"] = resumes
    if has_split(rc.data, rc.eval.split) and rank == 0:
        split = rc.eval.split
        ck = best_path if best_path.exists() else last
        final = build_model(rc).to(device)
        load_checkpoint(ck, model=final, map_location=device)
        ds = build_dataset(rc.data, split, T)
        metrics = evaluate(final, task, make_loader(ds, eval_bs), device, progress=progress)
        results.update({"checkpoint": ck.name, "split": split, "metrics": plain(metrics)})
        if getattr(ds, "protocol", None):
            results["protocol"] = ds.protocol
        atomic_write_text(folder / "results.json", json.dumps(plain(results), indent=2, allow_nan=True))
        proto = f" (protocol: {ds.protocol})" if getattr(ds, "protocol", None) else ""
        print_rank(rank, f"{split}{proto}: " + ", ".join(f"{k} {format_metric(k, v)}" for k, v in scalar_metrics(metrics).items()
                                                   if k != "count"))
    print_rank(rank, f"run folder: {folder}")
    if distributed:
        torch.distributed.barrier()
    return results


