"""``meteornet predict``: run a trained checkpoint on point files a user brings.

Input: one file per frame, oldest first (``.npy`` ``(N, 3+)``, ``.npz`` with ``points``,
KITTI ``.bin`` float32 x4, ``.ply`` / ``.pcd`` / ``.las`` through :mod:`meteornet.data.io`
when available), or a single ``.npy`` / ``.npz`` holding a whole sequence ``(T, N, 3)``.
Each frame is resampled to the checkpoint's points per frame (without replacement, or all
points plus a random remainder when it has fewer, as the MSRAction3D loader), the model
runs once, and the predictions are carried back to *every* input point: segmentation
labels from the nearest sampled point, flow by inverse-distance interpolation of the 3
nearest. Output: one ``.npz`` (written atomically) with the task's arrays.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from .. import ops
from ..tasks import build_task
from ..utils.atomic import atomic_savez
from .checkpoint import load_checkpoint
from .trainer import build_model, resolve_device


def read_frames(paths: list[str | os.PathLike]) -> list[np.ndarray]:
    """Frames ``(N_t, 3)`` float32 in the given order (see the module docstring)."""
    from ..data.io import read_points

    frames: list[tuple[str, np.ndarray]] = []
    for p in paths:
        arr = read_points(p)
        if arr.ndim == 3:
            if len(paths) != 1:
                raise ValueError(f"{p} holds a whole sequence {arr.shape}; give it alone, not with other files")
            frames.extend((f"{p}[{t}]", a) for t, a in enumerate(arr))
        else:
            frames.append((str(p), arr))
    for src, f in frames:
        if f.shape[0] == 0:
            raise ValueError(f"{src}: the frame holds no points")
        if not np.isfinite(f).all():
            raise ValueError(f"{src}: points contain NaN or inf")
    return [f for _, f in frames]


def resample(n_in: int, n: int, rng: np.random.Generator) -> np.ndarray:
    if n_in >= n:
        return np.sort(rng.choice(n_in, n, replace=False))
    extra = rng.choice(n_in, n - n_in, replace=True)
    return np.concatenate([np.arange(n_in), extra])


def _points_per_frame(config: dict) -> int:
    params = config["data"].get("params", {})
    if "num_points" in params:
        return int(params["num_points"])
    from ..data import registry

    ds = registry.build_dataset({**config["data"], "cache": "none", "train_size": 1, "val_size": 1, "test_size": 1},
                                "test", config["num_frames"])
    return int(ds[0]["points"].shape[1])


def predict(checkpoint: str | os.PathLike, inputs: list[str], output: str | os.PathLike, *, num_points: int | None = None,
            device: str = "auto", seed: int = 0) -> dict[str, Any]:
    state = load_checkpoint(checkpoint)
    config = state["config"]
    model = build_model(config)
    load_checkpoint(checkpoint, model=model)
    dev = resolve_device(device)
    model.to(dev).eval()
    task = build_task(config)
    T = config["num_frames"]
    frames = read_frames(inputs)
    if len(frames) != T:
        raise ValueError(f"{checkpoint} was trained on {T} frame(s); got {len(frames)} frame(s) from {len(inputs)} file(s)")
    if getattr(model, "grouping", "direct") == "chained":
        raise ValueError("predict does not take backward flow files yet: use a direct-grouping checkpoint")
    n = num_points or _points_per_frame(config)
    rng = np.random.Generator(np.random.PCG64(seed))
    picks = [resample(len(f), n, rng) for f in frames]
    pts = torch.from_numpy(np.stack([f[i] for f, i in zip(frames, picks)])).float().unsqueeze(0).to(dev)  # (1, T, n, 3)
    with torch.no_grad():
        out = task.forward(model, {"points": pts})
    result: dict[str, np.ndarray] = {}
    if task.name == "cls":
        prob = out.softmax(-1)[0]
        result = {"probabilities": prob.cpu().numpy(), "label": np.asarray(int(prob.argmax()))}
    elif task.name == "seg":
        prob = out.softmax(-1)[0]  # (T, n, K)
        for t, f in enumerate(frames):
            q = torch.from_numpy(f).float().unsqueeze(0).to(dev)
            nn1 = ops.knn(q, pts[:, t], 1).idx[0, :, 0]
            result[f"labels_{t}"] = prob[t].argmax(-1)[nn1].cpu().numpy()
            result[f"points_{t}"] = f
        result["labels"] = result[f"labels_{T - 1}"]
    else:
        ref = T - 2
        q = torch.from_numpy(frames[ref]).float().unsqueeze(0).to(dev)
        flow = ops.idw_interpolate(q, pts[:, ref], out, k=min(3, n))[0]
        result = {"flow": flow.cpu().numpy(), "points": frames[ref]}
    atomic_savez(output, **result)
    return result


def backward_flow_synthia(checkpoint: str | os.PathLike, root: str | os.PathLike, out: str | os.PathLike, *,
                          num_points: int | None = None, device: str = "auto", seed: int = 0,
                          progress: bool | None = None) -> dict[str, int]:
    """The paper's off-line flow for chained-flow grouping on Synthia: a two-frame scene-flow
    checkpoint (e.g. FlowNet3D trained on FlyingThings3D) estimates, for every prepared frame
    ``<SEQ>-<FFFFFF>.npz`` of ``root``, the flow of each of its points to the previous frame of
    its sequence (the frames given newest first, so the model's "next frame" is the previous
    one), carried from the sampled points to all points by inverse-distance weighting (k=3).
    A sequence's first frame gets zero flow. Writes ``out/<same name>.npz`` with
    ``backward_flow`` (atomic; existing outputs are kept, so a rerun resumes). Coordinates are
    taken relative to the frame's camera position, as the Synthia loader feeds them."""
    import sys
    from pathlib import Path

    from ..data.synthia import NAME

    state = load_checkpoint(checkpoint)
    config = state["config"]
    if state["config"]["task"] != "flow" or config["num_frames"] != 2:
        raise ValueError(f"{checkpoint} is a {config['task']} model on {config['num_frames']} frame(s); "
                         "backward flow needs a two-frame scene-flow model (task flow, num_frames 2)")
    model = build_model(config)
    load_checkpoint(checkpoint, model=model)
    dev = resolve_device(device)
    model.to(dev).eval()
    task = build_task(config)
    n = num_points or _points_per_frame(config)
    root, out = Path(root), Path(out)
    files = {}
    for f in root.glob("*.npz"):
        m = NAME.match(f.name)
        if m:
            files[(m.group(1), int(m.group(2)))] = f
    if not files:
        raise ValueError(f"{root} holds no prepared Synthia frames (<SEQ>-<FFFFFF>.npz)")
    out.mkdir(parents=True, exist_ok=True)
    counts = {"written": 0, "skipped": 0, "first_frames": 0}
    keys = sorted(files)
    bar = None
    if progress if progress is not None else sys.stderr.isatty():
        from tqdm.auto import tqdm

        bar = tqdm(total=len(keys), desc="backward flow", dynamic_ncols=True)
    for seq, fr in keys:
        dst = out / files[(seq, fr)].name
        if bar is not None:
            bar.update(1)
        if dst.exists():
            counts["skipped"] += 1
            continue
        with np.load(files[(seq, fr)], allow_pickle=False) as z:
            pc, center = z["pc"].astype(np.float64), z["center"].astype(np.float64)
        prev = max((k for k in files if k[0] == seq and k[1] < fr), default=None, key=lambda k: k[1])
        if prev is None:
            atomic_savez(dst, backward_flow=np.zeros((len(pc), 3), np.float32))
            counts["first_frames"] += 1
            continue
        with np.load(files[prev], allow_pickle=False) as z:
            pc_prev = z["pc"].astype(np.float64)
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, fr, *seq.encode()])))
        frames = [pc - center, pc_prev - center]  # newest first: the model's flow of frame 0 towards frame 1
        picks = [resample(len(f), n, rng) for f in frames]
        pts = torch.from_numpy(np.stack([f[i] for f, i in zip(frames, picks)])).float().unsqueeze(0).to(dev)
        with torch.no_grad():
            flow = task.forward(model, {"points": pts})
            q = torch.from_numpy(frames[0]).float().unsqueeze(0).to(dev)
            full = ops.idw_interpolate(q, pts[:, 0], flow, k=min(3, n))[0]
        atomic_savez(dst, backward_flow=full.cpu().numpy().astype(np.float32))
        counts["written"] += 1
    if bar is not None:
        bar.close()
    return counts
