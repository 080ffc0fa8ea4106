"""Tiny runs for the engine tests: a few steps of small models on a few generated samples."""

from __future__ import annotations

from pathlib import Path

import torch

from meteornet.config import as_run_config, resolve_config

TINY = {
    "flow": ("flow-synthetic-quick", ["data.params.num_points=64", "model.npoints=[32,16,8,4]", "model.nsample=8",
                                      "model.embed_mlp=[16,16]"]),
    "seg": ("seg-synthetic-quick", ["data.params.num_points=64", "model.npoints=[32,16,8,4]",
                                    "model.mlps=[[8,8],[8,16],[16,16],[16,16]]", "model.fp_mlps=[[16],[16],[16],[16]]"]),
    "cls": ("action-synthetic-quick", ["data.params.num_points=32", "data.params.num_frames=5", "model.npoints=[32,16,8]",
                                       "model.mlps=[[8,8],[8,16],[16,16],[16,32]]", "data.clip_stride=1"]),
}


def tiny_overrides(task: str, *more: str) -> list[str]:
    """The dotted overrides of the tiny run of ``task`` (on top of ``TINY[task][0]``, its preset)."""
    _, over = TINY[task]
    sizes = ["data.train_size=14", "data.val_size=14", "data.test_size=14"] if task == "cls" else \
        ["data.train_size=8", "data.val_size=4", "data.test_size=4"]
    return [*over, *sizes, "train.epochs=2", "train.batch_size=4", "log.progress=never", "log.tensorboard=false", *more]


def tiny_config(task: str, out: Path, *more: str) -> dict:
    return resolve_config(preset=TINY[task][0], overrides=[*tiny_overrides(task), f"out_dir={out}", *more])


def tiny_run(task: str, out: Path, *more: str) -> Path:
    """Train the tiny run of ``task`` into ``out`` (its options after ``more``); returns its best.pt."""
    from meteornet.engine.trainer import fit

    fit(tiny_config(task, out, *more))
    return out / "best.pt"


def weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["model"]


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def untrained_checkpoint(root: Path, frames: int = 3) -> tuple[Path, list[Path]]:
    """A checkpoint of the tiny seg network with initial weights (enough for the command line's
    checks) and ``frames`` point files of 64 points, in ``root``."""
    import numpy as np

    from meteornet.engine.checkpoint import save_checkpoint
    from meteornet.engine.build import build_model

    torch.manual_seed(0)
    cfg = tiny_config("seg", root / "run")
    path = root / "seg.pt"
    save_checkpoint(path, model=build_model(as_run_config(cfg)), config=cfg, epoch=1, step=0)
    files = []
    for t in range(frames):
        f = root / f"f{t}.npy"
        np.save(f, np.random.default_rng(t).uniform(-3, 3, (64, 3)).astype(np.float32))
        files.append(f)
    return path, files
