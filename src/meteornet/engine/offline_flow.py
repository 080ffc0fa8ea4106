"""``meteornet data backward-flow``: the paper's off-line backward flow of every prepared Synthia
frame, estimated by a two-frame scene-flow checkpoint, for chained-flow grouping."""

from __future__ import annotations

import os

import numpy as np

from ..utils.atomic import atomic_savez
from .predict import _load_flow_model, _two_frame_flow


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

    from ..data.real.synthia import NAME

    flow = _load_flow_model(checkpoint, device)
    if num_points:
        flow.num_points = num_points
    if flow.channels not in (0, 3):
        raise ValueError(f"{checkpoint} takes {flow.channels} feature channels per point; prepared Synthia frames "
                         "hold 3 (rgb)")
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
            rgb = z["rgb"] if flow.channels else None
        prev = max((k for k in files if k[0] == seq and k[1] < fr), default=None, key=lambda k: k[1])
        if prev is None:
            atomic_savez(dst, backward_flow=np.zeros((len(pc), 3), np.float32))
            counts["first_frames"] += 1
            continue
        with np.load(files[prev], allow_pickle=False) as z:
            pc_prev = z["pc"].astype(np.float64)
            rgb_prev = z["rgb"] if flow.channels else None
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, fr, *seq.encode()])))
        newer, older = pc - center, pc_prev - center
        if flow.channels:
            newer, older = np.concatenate([newer, rgb], 1), np.concatenate([older, rgb_prev], 1)
        # newest first: the model's flow of frame 0 towards frame 1
        atomic_savez(dst, backward_flow=_two_frame_flow(flow, newer.astype(np.float32), older.astype(np.float32), rng))
        counts["written"] += 1
    if bar is not None:
        bar.close()
    return counts
