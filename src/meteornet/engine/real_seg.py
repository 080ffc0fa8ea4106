"""A segmentation checkpoint scored on SemanticKITTI sequences (``meteornet eval --labelled``).

Every window of the network's T consecutive frames (the first T - 1 frames of a sequence start
none) predicts the labels of its newest frame, run as :mod:`meteornet.engine.extent` says (in tiles
of the trained extent where a scan is wider); the earlier frames are moved into the newest frame's
coordinates by the sequence's poses when it has them and the network was trained on frames with the
ego motion removed (the generated LiDAR streets' default), else left in their own. SemanticKITTI's
ids are mapped to the network's classes by name (:data:`meteornet.data.real.semantickitti.TO_SYNTHIA`);
points of ids that map to none of them are not scored. IoU per class over every scored point of
every window; mIoU over the classes both label sets share that occur in the labels or the
predictions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _newest_labels(loaded: Any, frames: list[np.ndarray], rng: np.random.Generator, side: float | None) -> np.ndarray:
    """The network's label of every point of the newest frame, whole or in tiles of ``side`` m."""
    from .carry import nearest_index
    from .extent import run_tiles

    if side is not None:
        return run_tiles(loaded, frames, side, rng)["labels"][-1]
    out, pts = loaded.run(frames, rng)
    return out[0, -1].argmax(-1)[nearest_index(frames[-1], pts[:, -1])].cpu().numpy()


def evaluate_semantickitti(loaded: Any, path: str | Path, *, seed: int = 0, tiling: str = "auto",
                           ignore_extent: bool = False, names: dict[str, str] | None = None) -> dict[str, Any]:
    from ..data.formats.bin_layouts import read_bin
    from ..data.real.semantickitti import TO_SYNTHIA, class_map, read_labels, read_sequence, sequence_folders
    from ..data.registry import class_names
    from .extent import PYTHON_NAMES, plan
    from .predict import valid_rows

    if loaded.rc.task != "seg":
        raise ValueError(f"{loaded.path} is a {loaded.rc.task} network; SemanticKITTI's labels score segmentation")
    if loaded.chained:
        raise ValueError(f"{loaded.path} uses chained-flow grouping; score a direct-grouping segmentation network")
    if loaded.channels > 1:
        raise ValueError(f"{loaded.path} takes {loaded.channels} feature channels; a SemanticKITTI scan has reflectance only")
    classes = class_names(loaded.rc.data.name)
    if classes is None:
        raise ValueError(f"{loaded.path}: its dataset {loaded.rc.data.name} names no classes to map SemanticKITTI's to")
    to_net = class_map(list(classes))
    lut = np.full(1 << 16, -1, np.int64)
    for sk, c in to_net.items():
        lut[sk] = c
    K, T = len(classes), loaded.num_frames
    ego = dict(loaded.rc.data.params).get("ego_motion", "remove")
    rng = np.random.Generator(np.random.PCG64(seed))
    confusion = np.zeros((K, K), np.int64)
    notes, scans, windows, how = [], [], 0, None
    for seq in sequence_folders(path):
        bins, labels, poses = read_sequence(seq)
        move = poses is not None and ego == "remove"
        by_icp = poses is None and loaded.aligns  # a network of aligned windows: ICP aligns them
        if poses is None and T > 1:
            notes.append(f"{seq}: no poses.txt: " + ("ICP aligns the frames of each window (into the newest's coordinates)"
                                                    if by_icp else "the frames of a window stay in their own coordinates"))
        cache: dict[int, np.ndarray] = {}
        for k in range(T - 1, len(bins)):
            frames = []
            for j in range(k - T + 1, k + 1):
                if j not in cache:
                    xyz, extra, _ = read_bin(bins[j], "kitti")
                    cache[j] = np.concatenate([xyz, extra["intensity"][:, None]], 1).astype(np.float32)
                f = cache[j]
                if move and j != k:  # into the newest frame's coordinates
                    m = np.linalg.inv(poses[k]) @ poses[j]
                    f = np.concatenate([f[:, :3] @ m[:3, :3].T.astype(np.float32) + m[:3, 3].astype(np.float32), f[:, 3:]], 1)
                frames.append(f)
            for old in [j for j in cache if j < k - T + 2]:
                del cache[old]
            valid = [valid_rows(f[:, :3]) for f in frames]
            net_frames = [np.ascontiguousarray(f[v, :3 + loaded.channels]) for f, v in zip(frames, valid)]
            if by_icp:
                from .ego import into_newest

                net_frames = into_newest(net_frames)[0]
            if how is None:
                how = plan(net_frames, loaded.trained, "seg", tiling=tiling,
                           ignore_extent=ignore_extent, what=loaded.path, names=names or PYTHON_NAMES)
                if how.note:
                    notes.append(how.note)
            pred = np.full(len(frames[-1]), -1, np.int64)
            pred[valid[-1]] = _newest_labels(loaded, net_frames, rng, how.side)
            truth = lut[read_labels(labels[k], len(frames[-1]))]
            scored = (truth >= 0) & (pred >= 0)
            np.add.at(confusion, (truth[scored], pred[scored]), 1)
            windows += 1
        scans.append(seq.name)
    if not windows:
        raise ValueError(f"{path}: no window of {T} consecutive frames in its sequences")
    tp = np.diag(confusion).astype(np.float64)
    union = confusion.sum(0) + confusion.sum(1) - np.diag(confusion)
    shared = sorted(set(to_net.values()))
    iou = {classes[c]: (float(tp[c] / union[c]) if union[c] else float("nan")) for c in shared}
    present = [v for v in iou.values() if np.isfinite(v)]
    mapping = {classes[c]: sorted(sk for sk, cc in to_net.items() if cc == c) for c in shared}
    return {"format": "semantickitti", "scans": scans, "windows": windows, "iou": iou,
            "miou": float(np.mean(present)) if present else float("nan"), "mapping": mapping,
            "unmapped_classes": [c for i, c in enumerate(classes) if i not in set(to_net.values())],
            "points": int(confusion.sum()), "notes": notes, "moved_by_poses": ego == "remove",
            "synthia_names": sorted(set(TO_SYNTHIA.values()))}
