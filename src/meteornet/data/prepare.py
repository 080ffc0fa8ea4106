"""``meteornet data prepare | check``: raw datasets -> prepared folders, and their validation.

``prepare`` runs one job per output file in a process pool, with a progress bar; an output
that exists is skipped (so an interrupted run resumes), every output is written atomically
(a temporary file renamed into place: a kill never leaves a half-written file), and a
summary lists what was written, skipped and why, and what failed and why. ``check`` reports
every problem of a prepared folder with its file.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..utils.paths import need_dir


@dataclass
class Summary:
    written: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)

    def report(self) -> str:
        lines = [f"{len(self.written)} written, {len(self.skipped)} skipped, {len(self.failed)} failed"]
        for name, why in self.skipped[:20]:
            lines.append(f"  skipped {name}: {why}")
        if len(self.skipped) > 20:
            lines.append(f"  ... and {len(self.skipped) - 20} more skipped")
        for name, why in self.failed:
            lines.append(f"  FAILED {name}: {why}")
        return "\n".join(lines)


def _run_job(job: tuple[Callable, tuple]) -> str | None:
    fn, args = job
    try:
        fn(*args)
        return None
    except Exception as e:  # noqa: BLE001 - reported per file in the summary
        return f"{type(e).__name__}: {e}"


def run_jobs(jobs: list[tuple[str, Path, Callable, tuple]], workers: int | None = None, progress: bool | None = None) -> Summary:
    """jobs: ``(name, output path, function, args)``; an existing output is skipped."""
    summary = Summary()
    todo = []
    for name, out, fn, args in jobs:
        if out.exists():
            summary.skipped.append((name, f"{out.name} exists"))
        else:
            todo.append((name, out, fn, args))
    if progress is None:
        progress = sys.stderr.isatty()
    workers = workers if workers is not None else min(len(todo), os.cpu_count() or 1)
    bar = None
    if progress and todo:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc="prepare", dynamic_ncols=True)
    if workers <= 1 or len(todo) <= 1:
        results = map(_run_job, [(fn, args) for _, _, fn, args in todo])
        pairs = zip(todo, results)
        for (name, _, _, _), err in pairs:
            (summary.failed.append((name, err)) if err else summary.written.append(name))
            if bar is not None:
                bar.update(1)
    else:
        with ProcessPoolExecutor(workers) as pool:
            for (name, _, _, _), err in zip(todo, pool.map(_run_job, [(fn, args) for _, _, fn, args in todo])):
                (summary.failed.append((name, err)) if err else summary.written.append(name))
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    return summary


# ----------------------------------------------------------------------------- MSRAction3D


def _msr_job(src: Path, dst: Path) -> None:
    from .msr_action import video_to_points, write_video

    frames = video_to_points(src)
    if not any(len(f) for f in frames):
        raise ValueError("every frame is empty (no pixel with depth > 0)")
    write_video(dst, frames)


def prepare_msr_action(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                       progress: bool | None = None) -> Summary:
    from .msr_action import NAME

    raw, out = Path(raw), Path(out)
    if not raw.is_dir():
        need_dir(raw, "raw folder")
    files = sorted(raw.iterdir())
    jobs, summary_skips = [], []
    for f in files:
        if f.suffix == ".bin" and NAME.match(f.name):
            jobs.append((f.name, out / (f.stem + ".npz"), _msr_job, (f, out / (f.stem + ".npz"))))
        elif f.is_file():
            summary_skips.append((f.name, "not an MSRAction3D depth video (aXX_sYY_eZZ_sdepth.bin)"))
    if not jobs:
        raise ValueError(f"{raw} holds no MSRAction3D depth videos (aXX_sYY_eZZ_sdepth.bin)")
    out.mkdir(parents=True, exist_ok=True)
    s = run_jobs(jobs, workers, progress)
    s.skipped = summary_skips + s.skipped
    return s


def check_msr_action(root: str | os.PathLike, allow_pickle: bool = False) -> list[str]:
    """Problems of a prepared MSRAction3D folder, each naming its file (empty: all good)."""
    from .msr_action import (
        NAME,
        NUM_CLASSES,
        TEST_SUBJECTS,
        TRAIN_SUBJECTS,
        parse_name,
        read_video,
    )

    root = Path(root)
    if not root.is_dir():
        return [f"{root}: folder does not exist"]
    problems, pickled = [], []
    seen: dict[str, set[int]] = {"train": set(), "test": set()}
    files = sorted(f for f in root.iterdir() if f.suffix == ".npz" and not f.name.startswith("."))
    if not files:
        return [f"{root}: no prepared videos (aXX_sYY_eZZ_sdepth.npz)"]
    for f in files:
        if not NAME.match(f.name):
            problems.append(f"{f.name}: not an MSRAction3D name (aXX_sYY_eZZ_sdepth.npz)")
            continue
        action, subject, _ = parse_name(f.name)
        if not 1 <= action <= NUM_CLASSES:
            problems.append(f"{f.name}: action {action} outside 1..{NUM_CLASSES}")
        if subject not in TRAIN_SUBJECTS + TEST_SUBJECTS:
            problems.append(f"{f.name}: subject {subject} outside 1..10")
        try:
            frames = read_video(f, allow_pickle)
        except ValueError as e:
            if "holds pickled frames" in str(e):  # the original code's format: the loader reads it when allowed
                pickled.append(f.name)
                seen["train" if subject in TRAIN_SUBJECTS else "test"].add(action)
            else:
                problems.append(f"{f.name}: {e}")
            continue
        if not frames:
            problems.append(f"{f.name}: no frames")
            continue
        empty = [t for t, fr in enumerate(frames) if len(fr) == 0]
        if empty:
            problems.append(f"{f.name}: empty frame(s) {empty[:5]}")
        if not all(np.isfinite(fr).all() for fr in frames):
            problems.append(f"{f.name}: NaN or inf coordinates")
        elif any(len(fr) and (fr[:, 2] <= 0).any() for fr in frames):
            problems.append(f"{f.name}: points with depth <= 0")
        seen["train" if subject in TRAIN_SUBJECTS else "test"].add(action)
    for split, actions in seen.items():
        missing = sorted(set(range(1, NUM_CLASSES + 1)) - actions)
        if missing:
            problems.append(f"{root}: the {split} split (subjects {'1-5' if split == 'train' else '6-10'}) has no video of action(s) {missing}")
    if pickled:
        problems.append(f"{root}: {len(pickled)} video(s) hold the original code's pickled point_clouds (e.g. {pickled[0]}): "
                        "the loader reads them with data.params.allow_pickle=true, and `meteornet data check msr_action "
                        f"{root} --allow-pickle` checks their contents (only for files you trust)")
    return problems


# ----------------------------------------------------------------------------- KITTI segmentation


def prepare_kitti_seg(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                      progress: bool | None = None, num_frames: int = 1, fov: bool = True) -> Summary:
    """``raw``: ``object/training/{velodyne,calib,label_2}`` (``image_2`` optional: its image
    sizes bound the camera view), for ``num_frames > 1`` also ``devkit/mapping/
    {train_mapping,train_rand}.txt`` and the raw drives ``raw/<date>/<drive>/
    {velodyne_points,oxts}/data``, and optionally ``ImageSets/{train,val}.txt`` (copied to the
    output). Writes ``<index>.npz`` per labelled frame (see
    :func:`meteornet.data.kitti.prepare_frame`)."""
    import shutil

    from .kitti import prepare_frame, read_mapping

    raw, out = need_dir(raw, "raw folder"), Path(out)
    velo = raw / "object" / "training" / "velodyne"
    if not velo.is_dir():
        raise FileNotFoundError(f"{velo} does not exist (expected the KITTI object benchmark under {raw})")
    mapping = read_mapping(raw / "devkit" / "mapping") if num_frames > 1 else None
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for f in sorted(velo.glob("*.bin")):
        i = int(f.stem)
        jobs.append((f.name, out / f"{f.stem}.npz", prepare_frame, (raw, i, out / f"{f.stem}.npz", num_frames, mapping, fov)))
    if not jobs:
        raise ValueError(f"{velo} holds no .bin files")
    s = run_jobs(jobs, workers, progress)
    for name in ("train.txt", "val.txt"):
        src, dst = raw / "ImageSets" / name, out / "ImageSets" / name
        if src.exists() and not dst.exists():
            dst.parent.mkdir(exist_ok=True)
            tmp = dst.with_name(f".{name}.tmp")
            shutil.copyfile(src, tmp)
            os.replace(tmp, dst)
    return s


def check_kitti_seg(root: str | os.PathLike) -> list[str]:
    """Problems of a prepared KITTI segmentation folder, each naming its file."""
    from .kitti import read_prepared, read_split

    root = Path(root)
    if not root.is_dir():
        return [f"{root}: folder does not exist"]
    files = sorted(f for f in root.glob("*.npz") if f.stem.isdigit())
    if not files:
        return [f"{root}: no prepared frames (<index>.npz)"]
    problems, sizes = [], set()
    for f in files:
        try:
            frames, labels = read_prepared(f)
        except ValueError as e:
            problems.append(str(e) if str(e).startswith(str(f)) else f"{f}: {e}")
            continue
        sizes.add(len(frames))
        empty = [t for t, fr in enumerate(frames) if len(fr) == 0]
        if empty:
            problems.append(f"{f}: empty frame(s) {empty}")
    if len(sizes) > 1:
        problems.append(f"{root}: frames were prepared with different --frames ({sorted(sizes)} frames per file)")
    names = {f.stem for f in files}
    for split in ("train", "val"):
        lst = root / "ImageSets" / f"{split}.txt"
        if not lst.exists():
            problems.append(f"{lst}: missing (the {split} split list)")
            continue
        try:
            listed = read_split(lst)
        except ValueError as e:
            problems.append(str(e))
            continue
        missing = [n for n in listed if n not in names]
        if missing:
            problems.append(f"{lst}: {len(missing)} listed frame(s) are not prepared: {', '.join(missing[:5])}")
    return problems


# ----------------------------------------------------------------------------- FlyingThings3D


def prepare_flyingthings3d(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                           progress: bool | None = None, train_samples: int | None = 20000, test_samples: int | None = 2000,
                           num_points: int = 8192, seed: int = 0, depth_cut: float = 35.0,
                           occlusion_tol: float = 1.0, axes: str = "flownet3d", mask_rule: str = "disparity") -> Summary:
    """Raw FlyingThings3D (``disparity/``, ``disparity_change/``, ``optical_flow/``; see
    :mod:`meteornet.data.flyingthings3d`) -> ``out/train/<L>_<NNNN>_<t>.npz`` and
    ``out/test/...``: ``train_samples`` / ``test_samples`` 4-frame sequences drawn from the
    TRAIN / TEST videos (the paper: 20,000 / 2,000; None = all)."""
    from .flyingthings3d import prepare_sample, sample_list

    if axes not in ("flownet3d", "image"):
        raise ValueError(f"axes must be 'flownet3d' (y up, FlowNet3D's files) or 'image' (y down), got {axes!r}")
    if mask_rule not in ("disparity", "flownet3d"):
        raise ValueError(f"mask_rule must be 'disparity' or 'flownet3d', got {mask_rule!r}")
    raw, out = need_dir(raw, "raw folder"), Path(out)
    if not (raw / "disparity").is_dir():
        raise FileNotFoundError(f"{raw / 'disparity'} does not exist (expected the raw FlyingThings3D release under {raw})")
    jobs = []
    for split, count, sub in (("TRAIN", train_samples, "train"), ("TEST", test_samples, "test")):
        for letter, number, t in sample_list(raw, split, count, seed):
            dst = out / sub / f"{letter}_{number}_{t:04d}.npz"
            jobs.append((f"{split}/{letter}/{number}/{t:04d}", dst, prepare_sample,
                         (raw, split, letter, number, t, dst, num_points, seed, depth_cut, occlusion_tol, axes, mask_rule)))
    if not jobs:
        raise ValueError(f"{raw / 'disparity'} holds no TRAIN or TEST videos (<SPLIT>/<A|B|C>/<NNNN>/left/*.pfm)")
    for sub in ("train", "test"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    return run_jobs(jobs, workers, progress)


def _check_flow_file(f: Path, num_frames: int = 4) -> list[str]:
    from .scene_flow_files import MultiFrameFiles

    ds = MultiFrameFiles([f], 1, 0, num_frames)
    try:
        frames, flow, mask, backward = ds.read(0)
    except ValueError as e:
        return [str(e) if str(e).startswith(str(f)) else f"{f}: {e}"]
    problems = []
    if not mask.any():
        problems.append(f"{f}: mask is all False (no valid reference point)")
    if np.abs(flow).max() > 1e3:
        problems.append(f"{f}: flow reaches {np.abs(flow).max():.3g} (broken disparity?)")
    return problems


def check_flyingthings3d(root: str | os.PathLike) -> list[str]:
    """Problems of a prepared multi-frame FlyingThings3D folder (``train/``, ``test/``)."""
    root = Path(root)
    if not root.is_dir():
        return [f"{root}: folder does not exist"]
    problems = []
    for sub in ("train", "test"):
        files = sorted((root / sub).glob("*.npz")) if (root / sub).is_dir() else []
        if not files:
            problems.append(f"{root / sub}: no samples (the {sub} split is empty)")
        for f in files:
            problems += _check_flow_file(f)
    return problems


def check_kitti_meteornet(root: str | os.PathLike) -> list[str]:
    """Problems of a folder of MeteorNet's multi-frame KITTI ``<id>.npz`` files."""
    root = Path(root)
    files = sorted(root.glob("*.npz")) if root.is_dir() else []
    if not files:
        return [f"{root}: no <id>.npz samples"]
    problems = [p for f in files for p in _check_flow_file(f)]
    if len(files) <= 100:
        problems.append(f"{root}: {len(files)} samples; the paper's split trains on the first 100 and tests on the rest")
    return problems


# ----------------------------------------------------------------------------- Synthia 4D


def prepare_synthia(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                    progress: bool | None = None, num_points: int = 16384, downsample: float = 16.0, seed: int = 0,
                    file_list: str | os.PathLike | None = None) -> Summary:
    """Raw SYNTHIA-SEQS folders -> ``out/<SEQ>-<FFFFFF>.npz`` (see :mod:`meteornet.data.synthia`);
    every frame of every sequence, or those of ``file_list``. Frames of sequences outside the
    paper's splits are prepared too and reported as skipped-from-splits in the summary."""
    from .synthia import prepare_frame, read_file_list, sequence_frames, split_of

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
    from .synthia import DROPPED_IDS, NAME, RAW_TO_LABEL, SPLIT_FRAMES, SPLITS, released_split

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


def _check_flow_dataset(ds) -> list[str]:
    problems = []
    for i, f in enumerate(ds.files):
        try:
            frames, flow, mask, *_ = ds.read(i)
        except (ValueError, OSError) as e:
            problems.append(str(e) if str(e).startswith(str(f)) else f"{f}: {e}")
            continue
        if not np.asarray(mask).any():
            problems.append(f"{f}: no valid reference point (mask all False)")
    return problems


def check_flyingthings3d_flownet3d(root: str | os.PathLike) -> list[str]:
    """Problems of FlowNet3D's FlyingThings3D folder (``TRAIN*.npz``, ``TEST*.npz``)."""
    from .scene_flow_files import FlyingThings3DFlowNet3D

    problems = []
    for split in ("train", "test"):
        try:
            problems += _check_flow_dataset(FlyingThings3DFlowNet3D(root, split))
        except ValueError as e:
            problems.append(f"{root}: the {split} split: {e}")
    return problems


def check_kitti_flownet3d(root: str | os.PathLike) -> list[str]:
    """Problems of FlowNet3D's KITTI folder (``*.npz`` with ``pos1, pos2, gt``)."""
    from .scene_flow_files import KITTIFlowNet3D

    try:
        return _check_flow_dataset(KITTIFlowNet3D(root))
    except ValueError as e:
        return [f"{root}: {e}"]


def check_hplflownet(root: str | os.PathLike) -> list[str]:
    """Problems of HPLFlowNet-style folders (``<root>/{train,val}/<sample>/pc1.npy, pc2.npy``)."""
    from .scene_flow_files import HPLFlowNetFolders

    root = Path(root)
    subs = [root / s for s in ("train", "val") if (root / s).is_dir()] or [root]
    problems = []
    for sub in subs:
        try:
            problems += _check_flow_dataset(HPLFlowNetFolders(sub))
        except ValueError as e:
            problems.append(f"{sub}: {e}")
    return problems


def prepare_kitti_flow(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                       progress: bool | None = None, kitti_raw: str | os.PathLike | None = None,
                       nearest: bool = False) -> Summary:
    """The KITTI scene flow 2015 release (``raw``) and the KITTI raw drives (``kitti_raw``) ->
    MeteorNet's multi-frame ``out/<ID>.npz`` as ``gen_kitti_flow.py`` writes them (see
    :mod:`meteornet.data.kitti_flow`); read by ``data.name: kitti_meteornet``."""
    from .kitti_flow import sample_jobs

    if kitti_raw is None:
        raise ValueError("kitti_flow needs the KITTI raw drives too (--kitti-raw DIR with <date>/<drive>/velodyne_points)")
    raw, kitti_raw, out = Path(raw), Path(kitti_raw), Path(out)
    need_dir(raw, "scene flow release (devkit/, training/)")
    need_dir(kitti_raw, "KITTI raw drives folder (<date>/...)")
    jobs, skipped = sample_jobs(raw, kitti_raw, out, nearest)
    if not jobs:
        raise ValueError(f"{raw / 'devkit/mapping/train_mapping.txt'} maps no sample to the raw drives")
    out.mkdir(parents=True, exist_ok=True)
    s = run_jobs(jobs, workers, progress)
    s.skipped += skipped
    return s


PREPARERS = {"msr_action": prepare_msr_action, "kitti_seg": prepare_kitti_seg, "flyingthings3d": prepare_flyingthings3d,
             "synthia": prepare_synthia, "kitti_flow": prepare_kitti_flow}
CHECKERS = {"msr_action": check_msr_action, "kitti_seg": check_kitti_seg, "flyingthings3d": check_flyingthings3d,
            "kitti_meteornet": check_kitti_meteornet, "synthia": check_synthia,
            "flyingthings3d_flownet3d": check_flyingthings3d_flownet3d, "kitti_flownet3d": check_kitti_flownet3d,
            "hplflownet": check_hplflownet}
