"""fit: train a configuration, task-agnostic (a :class:`meteornet.tasks.Task` says what goes
into the model, the loss and the metrics).

``fit`` reads as its steps: the configuration made typed once (a :class:`RunConfig`, handed
down to every builder) -> the process set up -> the run built -> its folder opened
(:class:`.run_folder.RunFolder`, which owns every file of the run and its lock) -> resumed or
started -> the epochs (:mod:`.epoch`) -> the test -> the folder closed.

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

import math
import os
import time
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from ..config import RunConfig, as_run_config, run_dir
from ..data.registry import EpochItems, build_dataset
from ..data.pipeline.transforms import Augment
from ..models import count_parameters
from ..tasks import Task, build_task
from .build import (
    EpochSampler,
    build_model,
    check_eval_split,
    checkpoint_protocol,
    check_flow_reference,
    has_split,
    lr_factor,
    make_loader,
    resolve_device,
)
from .checkpoint import load_checkpoint, load_weights, set_rng_state
from .epoch import Interrupts, Loop, NonFiniteLossError, Process, Record, train_one_epoch
from .evaluate import evaluate, format_metric, scalar_metrics, validate
from .logs import Logger, print_rank, show_progress
from .run_folder import RunFolder

__all__ = ["NonFiniteLossError", "TrainingInterrupted", "build_model", "evaluate", "fit", "plain"]


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) during training: the run finished its step, wrote a resumable
    ``last.pt`` and stopped; ``str()`` says how to resume."""


def plain(x: Any) -> Any:
    """Tuples -> lists, tensors -> lists/numbers, recursively (for YAML / JSON / checkpoints)."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, torch.Tensor):
        return x.tolist()
    return x


def fit(config: dict | RunConfig, *, resume: bool = False, out_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Train as ``config`` says (a resolved configuration, see :mod:`meteornet.config`, or its
    :class:`RunConfig`); return the final results (also written to ``results.json``).
    ``resume=True`` continues from ``last.pt`` of the run folder, which must have been written
    for the same configuration (see :data:`.run_folder.MAY_CHANGE_ON_RESUME`).
    ``train.threads`` and ``train.deterministic`` apply for the run only: torch's thread
    count and deterministic mode are restored when it returns or fails."""
    rc = as_run_config(config)  # the typed configuration: made once per run, handed down
    written = plain(config if isinstance(config, dict) else asdict(rc))  # config.yaml's and the checkpoints'
    threads = torch.get_num_threads()
    det, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    folder = None
    try:
        proc = _set_up(rc)
        folder = RunFolder(out_dir if out_dir is not None else run_dir(rc), proc.rank, csv=bool(rc.log.csv))
        return _fit(written, rc, folder, proc, resume)
    finally:
        if folder is not None:
            folder.close()
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(det, warn_only=warn_only)


def _fit(config: dict, rc: RunConfig, folder: RunFolder, proc: Process, resume: bool) -> dict[str, Any]:
    folder.check(resume)
    check_eval_split(rc)
    # nothing is written before the model and the data are built and every check has passed:
    # a refused run leaves no folder, a refused --resume leaves the folder as it was
    built = _Built.of(rc, proc)
    state = changes = None
    if resume:  # every check of the checkpoint before anything is written
        state, changes = folder.read_resume(rc, proc.device, proc.world)
        done = folder.finished(state, rc)
        if done is not None:
            print_rank(proc.rank, f"{folder.path} has finished its {state['epoch']} epoch(s): nothing to train, nothing "
                                  "rewritten (raise train.epochs to train on)")
            return done
    state, changes = folder.open(config, rc, resume, state, changes, proc.device, proc.world)
    t = rc.train
    # foreach: one multi-tensor update for all parameters (PyTorch picks it on CUDA only; on a CPU
    # the per-parameter loop is a sixth of a small network's step)
    params = built.model.parameters()
    optimizer = (torch.optim.SGD(params, lr=t.lr, momentum=t.momentum, weight_decay=t.weight_decay, foreach=True)
                 if t.optimizer == "sgd" else torch.optim.Adam(params, lr=t.lr, weight_decay=t.weight_decay, foreach=True))
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, t, proc.world, built.steps_per_epoch))
    loop = Loop(rc, config, folder, proc, built.model, built.task, optimizer, scheduler, built.loader, built.sampler,
                built.steps_per_epoch)
    rec, start = _resume(loop, state, changes) if state is not None else _start(loop, built.train_raw)
    _ready(loop, built.val_set, rec.history if resume else [])
    print_rank(proc.rank, f"{rc.model['name']}: {count_parameters(loop.model):,} parameters; {len(built.train_raw)} "
                          f"training samples, {loop.steps_per_epoch} steps per epoch x {t.epochs} epochs; device "
                          f"{proc.device}, {proc.world} process(es)")
    _epochs(loop, rec, *start)
    return _test(loop, rec)


def _dist() -> tuple[int, int, bool]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size(), True
    return 0, 1, False


def _set_up(rc: RunConfig) -> Process:
    """This process for the run: DDP under torchrun, threads, determinism, device, seed."""
    rank, world, distributed = _dist()
    t = rc.train
    if t.threads:
        torch.set_num_threads(int(t.threads))
    if t.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    device = resolve_device(t.device)
    if distributed and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        torch.cuda.set_device(device)
    torch.manual_seed(int(rc.seed))
    return Process(rank, world, distributed, device)


@dataclass
class _Built:
    """What the configuration builds before the run folder is touched."""

    task: Task
    model: nn.Module
    train_raw: Any
    val_set: Any
    sampler: EpochSampler
    loader: DataLoader
    steps_per_epoch: int

    @classmethod
    def of(cls, rc: RunConfig, proc: Process) -> "_Built":
        t, T, seed = rc.train, rc.num_frames, int(rc.seed)
        task = build_task(rc)
        model = build_model(rc).to(proc.device)
        if proc.distributed and t.sync_bn:  # before the optimizer takes the parameters
            from ..nn.sync_bn import convert_batchnorm

            convert_batchnorm(model)
        train_raw = build_dataset(rc.data, "train", T)
        train_set = EpochItems(train_raw, Augment.from_config(rc.data.augment), seed, rc.data.resample)
        if rc.eval.protocol == "best-test-epoch":  # the papers' protocol: the test split chooses best.pt
            if not has_split(rc.data, "test"):
                raise ValueError(f"eval.protocol best-test-epoch needs a test split; {rc.data.name} has none here")
            val_set = build_dataset(rc.data, "test", T)
        else:
            val_set = build_dataset(rc.data, "val", T) if has_split(rc.data, "val") else None
        for ds in (train_raw, val_set):
            if ds is not None:
                check_flow_reference(model, ds)
        sampler = EpochSampler(train_set, proc.world, proc.rank, shuffle=True, seed=seed, drop_last=True)
        bs = t.batch_size
        loader = make_loader(train_set, bs, sampler, t.num_workers, drop_last=True)
        if len(sampler) < bs:
            raise ValueError(f"train.batch_size={bs} exceeds the {len(sampler)} training samples per process")
        return cls(task, model, train_raw, val_set, sampler, loader, len(sampler) // bs)


def _resume(loop: Loop, state: dict, changes: dict) -> tuple[Record, tuple[int, int, float]]:
    """Everything of ``state`` (last.pt) back in place; the record and where to start
    (epoch, step within it, the epoch's time before the interruption)."""
    folder, rank = loop.folder, loop.proc.rank
    load_weights(loop.model, state, folder.last)
    ex = state["extra"]
    loop.resumes = list(ex.get("resumes", []))
    loop.inputs = ex.get("inputs")
    if changes:
        loop.resumes.append({"epoch": state["epoch"], "step": state["step"],
                             "changes": {k: [plain(a), plain(b)] for k, (a, b) in changes.items()}})
        print_rank(rank, f"resuming with changes from epoch {state['epoch'] + 1}: "
                         + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changes.items()))
    loop.optimizer.load_state_dict(state["optimizer"])
    loop.scheduler.load_state_dict(state["scheduler"])
    start_epoch, start_step = state["epoch"], ex["step_in_epoch"]
    rec = Record(state["step"], ex["history"], ex["best"], ex.get("best_epoch"), ex["running"])
    if rec.best_epoch is not None and rec.best_epoch == state["epoch"] and start_step == 0:
        folder.restore_best(rec.best_epoch)
    loop.task.load_state(ex["task"])
    set_rng_state(state["rng"])
    folder.write_config(loop.config)  # the checks passed
    print_rank(rank, f"resuming {folder.path} after {start_epoch} finished epoch(s), at step {start_step} of epoch "
                     f"{start_epoch + 1}")
    return rec, (start_epoch, start_step, float(ex.get("epoch_seconds", 0.0)))


def _start(loop: Loop, train_raw: Any) -> tuple[Record, tuple[int, int, float]]:
    """A new run: ``train.init_from``'s weights, the task's setup on the training data."""
    t, proc = loop.train, loop.proc
    if t.init_from:
        load_checkpoint(t.init_from, model=loop.model, map_location=proc.device)  # weights only; shapes must fit
        print_rank(proc.rank, f"initialised from {t.init_from}")
    loop.task.setup(loop.model, train_raw, loop.rc)
    from .extent import training_inputs

    loop.inputs = training_inputs(train_raw)  # what predict compares a user's frames with
    torch.manual_seed(int(loop.rc.seed) + proc.rank)  # dropout etc. differ per process; the weights are broadcast by DDP
    return Record(), (0, 0, 0.0)


def _ready(loop: Loop, val_set: Any, history: list[dict]) -> None:
    """The network as it trains (DDP, torch.compile), the validation loader, the logs
    (history.csv again from the record: a kill after last.pt but before history.csv)."""
    t, proc = loop.train, loop.proc
    loop.net = loop.model
    if proc.distributed:
        loop.net = nn.parallel.DistributedDataParallel(loop.model, device_ids=[proc.device.index]
                                                       if proc.device.type == "cuda" else None)
    if t.compile:  # the training forward and backward through Inductor (validation and checkpoints use the module)
        loop.net = torch.compile(loop.net, fullgraph=not proc.distributed)
    if val_set is not None:
        loop.val_loader = make_loader(val_set, loop.rc.eval.batch_size or t.batch_size)
    loop.logger = Logger(loop.folder.path, loop.rc.log, proc.rank)
    if history:
        loop.folder.write_history(history)
    loop.progress = show_progress(loop.rc.log, proc.rank)


def _better(task: Task, new: float, old: float | None) -> bool:
    if old is None or (isinstance(old, float) and math.isnan(old)):
        return not math.isnan(new)
    return new > old if task.higher_is_better else new < old


def _epochs(loop: Loop, rec: Record, start_epoch: int, start_step: int, carried_seconds: float) -> None:
    """The epochs from ``start_epoch`` (at ``start_step`` of it) to ``train.epochs``: at each end
    validation, last.pt, best.pt, history.csv. Raises :class:`TrainingInterrupted` after a Ctrl-C."""
    t, folder, task = loop.train, loop.folder, loop.task
    bs = t.batch_size
    loop.interrupts = Interrupts(active=not loop.proc.distributed)
    try:
        for epoch in range(start_epoch, t.epochs):
            loop.sampler.set_epoch(epoch)
            skip = start_step if epoch == start_epoch else 0
            loop.sampler.start = skip * bs
            if skip == 0:
                rec.running = [0.0, 0]
            loop.net.train()
            loop.epoch_t0 = time.perf_counter() - (carried_seconds if epoch == start_epoch and skip else 0.0)
            stopped, done = train_one_epoch(loop, rec, epoch, skip)
            if stopped and done < loop.steps_per_epoch:
                loop.checkpoint(rec, folder.last, epoch, done)
                break
            seconds = time.perf_counter() - loop.epoch_t0
            row: dict[str, Any] = {"epoch": epoch + 1, "step": rec.global_step,
                                   "train_loss": rec.running[0] / max(rec.running[1], 1),
                                   "lr": loop.optimizer.param_groups[0]["lr"], "seconds": round(seconds, 3)}
            is_best = False
            if loop.val_loader is not None and ((epoch + 1) % t.eval_every == 0 or epoch + 1 == t.epochs):
                metrics = validate(loop.model, task, loop.val_loader, loop.proc.device)
                row.update({f"val_{k}": v for k, v in metrics.items()})
                loop.logger.scalars("val", metrics, rec.global_step)
                if _better(task, metrics[task.main_metric], rec.best):
                    rec.best, is_best = metrics[task.main_metric], True
            loop.logger.scalars("epoch", {"train_loss": row["train_loss"], "seconds": seconds}, rec.global_step)
            rec.history.append(row)
            if is_best or loop.val_loader is None:
                rec.best_epoch = epoch + 1
            # last.pt is the record a resume starts from; best.pt and history.csv follow it
            loop.checkpoint(rec, folder.last, epoch + 1, 0)
            if is_best or loop.val_loader is None:
                loop.checkpoint(rec, folder.best, epoch + 1, 0)
            folder.write_history(rec.history)
            msg = f"epoch {epoch + 1}/{t.epochs}: loss {row['train_loss']:.4f}, {seconds:.1f} s"
            if loop.val_loader is not None and f"val_{task.main_metric}" in row:
                msg += f", val {task.main_metric} {row[f'val_{task.main_metric}']:.4f}" + (" (best)" if is_best else "")
            print_rank(loop.proc.rank, msg)
            if stopped:
                break
    finally:
        loop.interrupts.restore()
    loop.logger.close()
    if loop.interrupts.asked:
        raise TrainingInterrupted(f"interrupted at step {rec.global_step} ({len(rec.history)} epoch(s) finished); "
                                  f"{folder.last} is saved: continue with the same command and --resume")


def _test(loop: Loop, rec: Record) -> dict[str, Any]:
    """The run's results: its record, and the metrics of best.pt (else last.pt) on
    ``eval.split`` where the data has it (results.json)."""
    rc, folder, proc = loop.rc, loop.folder, loop.proc
    history = rec.history
    seconds = sum(r["seconds"] for r in history)
    results: dict[str, Any] = {"run": str(folder.path), "epochs_done": len(history), "steps": rec.global_step,
                               "parameters": count_parameters(loop.model), "train_seconds": round(seconds, 3),
                               "seconds_per_epoch": round(seconds / max(len(history), 1), 3)}
    if loop.resumes:
        results["resumes"] = loop.resumes
    if has_split(rc.data, rc.eval.split) and proc.rank == 0:
        split = rc.eval.split
        ck = folder.best if folder.best.exists() else folder.last
        final = build_model(rc).to(proc.device)
        load_checkpoint(ck, model=final, map_location=proc.device)
        ds = build_dataset(rc.data, split, rc.num_frames)
        metrics = evaluate(final, loop.task, make_loader(ds, rc.eval.batch_size or rc.train.batch_size), proc.device,
                           progress=loop.progress)
        results.update({"checkpoint": ck.name, "split": split, "metrics": plain(metrics),
                        "checkpoint_protocol": checkpoint_protocol(rc)})
        protocol = getattr(ds, "protocol", None)
        if protocol:
            results["protocol"] = protocol
        folder.write_results(plain(results))
        print_rank(proc.rank, f"{split}" + (f" (protocol: {protocol})" if protocol else "")
                   + f" [{ck.name}: {results['checkpoint_protocol']}]: "
                   + ", ".join(f"{k} {format_metric(k, v)}" for k, v in scalar_metrics(metrics).items() if k != "count"))
    print_rank(proc.rank, f"run folder: {folder.path}")
    if proc.distributed:
        torch.distributed.barrier()
    return results
