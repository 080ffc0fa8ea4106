"""Synthia 4D's raw preparation and its check (``meteornet data prepare | check synthia``):
SYNTHIA-SEQS frames to point clouds (the four omni views back-projected, a distance-weighted
draw, farthest point sampling), as the released preprocessing does; the loader and the raw
formats are :mod:`meteornet.data.real.synthia`'s."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from ...utils.paths import need_dir
from .jobs import Summary, run_jobs
from .synthia import (
    CAMERA,
    DROPPED_IDS,
    NAME,
    RAW_TO_LABEL,
    SPLIT_FRAMES,
    SPLITS,
    VIEWS,
    read_file_list,
    read_intrinsics,
    released_split,
    split_of,
    view_points,
)


def fps_indices(points: np.ndarray, k: int) -> np.ndarray:
    """Farthest point sampling of ``k`` of ``points`` with :func:`meteornet.ops.farthest_point_sample`
    (exact, from the first point; as fast as fpsample's bucket FPS at this size, see
    benchmarks/bench_prepare_fps.py)."""
    from ... import ops

    if len(points) <= k:
        return np.arange(len(points))
    return ops.farthest_point_sample(torch.from_numpy(points[None].astype(np.float32)), k, start="first")[0].numpy()


def prepare_frame(raw: Path, seq: str, frame: int, out: Path, num_points: int = 16384, downsample: float = 16.0,
                  crop: float = 25.0, seed: int = 0) -> None:
    from ...utils.atomic import atomic_savez

    seq_dir = raw / seq
    intr = read_intrinsics(seq_dir / "CameraParams" / "intrinsics.txt")
    parts = [view_points(seq_dir, v, frame, intr) for v in VIEWS]
    pc = np.concatenate([p[0] for p in parts])
    rgb = np.concatenate([p[1] for p in parts])
    ids = np.concatenate([p[2] for p in parts])
    center = parts[-1][3][:3, 3]
    keep = (np.abs(pc - center).max(1) < crop) & ~np.isin(ids, DROPPED_IDS)
    pc, rgb, ids = pc[keep], rgb[keep], ids[keep]
    if len(pc) < num_points:
        raise ValueError(f"{seq} frame {frame:06d}: only {len(pc)} points within {crop} m, fewer than {num_points}")
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, frame, *seq.encode()])))
    dist = np.linalg.norm(pc - center, axis=1)
    n = max(num_points, int(len(pc) / downsample))
    if n < len(pc) and dist.sum() > 0:
        prob = np.maximum(dist, 1e-6)
        sel = rng.choice(len(pc), n, replace=False, p=prob / prob.sum())
        pc, rgb, ids = pc[sel], rgb[sel], ids[sel]
    sel = fps_indices(pc, num_points)
    atomic_savez(out, pc=pc[sel].astype(np.float32), rgb=(rgb[sel] / 255.0).astype(np.float32),
                 semantic=ids[sel].astype(np.uint8), center=center.astype(np.float32))


def sequence_frames(raw: Path) -> list[tuple[str, int]]:
    """(sequence, frame) of every frame with a depth image of the first view."""
    out = []
    for d in sorted(raw.glob("SYNTHIA-SEQS-*")):
        if d.is_dir():
            out += [(d.name, int(f.stem)) for f in sorted((d / "Depth" / CAMERA / VIEWS[0]).glob("*.png")) if f.stem.isdigit()]
    return out


def prepare_synthia(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                    progress: bool | None = None, num_points: int = 16384, downsample: float = 16.0, seed: int = 0,
                    file_list: str | os.PathLike | None = None) -> Summary:
    """Raw SYNTHIA-SEQS folders -> ``out/<SEQ>-<FFFFFF>.npz`` (see :mod:`meteornet.data.real.synthia`);
    every frame of every sequence, or those of ``file_list``. Frames of sequences outside the
    paper's splits are prepared too and reported as skipped-from-splits in the summary."""

    raw, out = Path(raw), Path(out)
    if not raw.is_dir():
        need_dir(raw, "raw folder")
    frames = read_file_list(Path(file_list)) if file_list else sequence_frames(raw)
    if not frames:
        raise ValueError(f"{raw} holds no SYNTHIA-SEQS-*/Depth/Stereo_Left/Omni_B/*.png frames")
    notes = sorted({seq for seq, _ in frames if split_of(seq) is None})
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(f"{seq}/{fr:06d}", out / f"{seq}-{fr:06d}.npz", prepare_frame,
             (raw, seq, fr, out / f"{seq}-{fr:06d}.npz", num_points, downsample, 25.0, seed)) for seq, fr in frames]
    s = run_jobs(jobs, workers, progress)
    s.skipped += [(seq, "prepared, but in none of the paper's splits (use data.params.file_list)") for seq in notes]
    return s


def check_synthia(root: str | os.PathLike, num_points: int | None = None) -> list[str]:
    """Problems of a prepared Synthia folder: unreadable or malformed frames, NaN, raw ids
    that should not be there (Sky / Reserved) or out of range, and the split coverage."""

    listed = {k: released_split(k) for k in SPLITS}
    root = Path(root)
    if not root.is_dir():
        return [f"{root}: folder does not exist"]
    files = sorted(f for f in root.glob("*.npz") if not f.name.startswith("."))
    if not files:
        return [f"{root}: no prepared frames (<SEQ>-<FFFFFF>.npz)"]
    problems, counts = [], {k: 0 for k in SPLITS}
    for f in files:
        m = NAME.match(f.name)
        if not m:
            problems.append(f"{f.name}: not a prepared Synthia name (SYNTHIA-SEQS-XX-WEATHER-FFFFFF.npz)")
            continue
        try:
            with np.load(f, allow_pickle=False) as z:
                missing = [k for k in ("pc", "rgb", "semantic", "center") if k not in z.files]
                if missing:
                    problems.append(f"{f.name}: lacks key(s) {', '.join(missing)}")
                    continue
                pc, rgb, sem, center = z["pc"], z["rgb"], z["semantic"], z["center"]
        except Exception as e:  # noqa: BLE001 - reported per file
            problems.append(f"{f.name}: unreadable ({type(e).__name__}: {e})")
            continue
        if num_points is None:
            num_points = len(pc)  # the first frame sets the size (16384 unless prepared with --points)
        if pc.shape != (num_points, 3) or rgb.shape != (num_points, 3) or sem.shape != (num_points,) or center.shape != (3,):
            problems.append(f"{f.name}: shapes pc {pc.shape}, rgb {rgb.shape}, semantic {sem.shape}, center {center.shape}; "
                            f"expected ({num_points}, 3), ({num_points}, 3), ({num_points},), (3,)")
            continue
        if not (np.isfinite(pc).all() and np.isfinite(center).all()):
            problems.append(f"{f.name}: NaN or inf coordinates")
        if not np.isfinite(rgb).all() or rgb.min() < 0 or rgb.max() > 1:
            problems.append(f"{f.name}: rgb outside [0, 1]")
        if sem.max() >= len(RAW_TO_LABEL):
            problems.append(f"{f.name}: semantic ids above {len(RAW_TO_LABEL) - 1}")
        elif np.isin(sem, DROPPED_IDS).any():
            problems.append(f"{f.name}: holds Sky / Reserved points (ids {sorted(set(sem[np.isin(sem, DROPPED_IDS)].tolist()))})")
        elif np.isfinite(pc).all() and np.abs(pc - center).max() >= 25.0 + 1e-3:
            problems.append(f"{f.name}: points beyond the 25 m crop around center")
        key = (m.group(1), int(m.group(2)))
        split = next((k for k in SPLITS if key in listed[k]), None)
        if split:
            counts[split] += 1
    for split, n in counts.items():
        if n == 0:
            problems.append(f"{root}: the {split} split ({', '.join(SPLITS[split])}) has no frame")
        elif n != SPLIT_FRAMES[split]:
            print(f"note: {split} has {n} frames (the paper's full split: {SPLIT_FRAMES[split]})")
    return problems
