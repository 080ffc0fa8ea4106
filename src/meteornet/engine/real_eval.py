"""``meteornet eval --labelled PATH``: a scene-flow checkpoint scored on real labelled LiDAR scans.

Formats (``detect`` tells them apart):

* ``av2``: Argoverse 2 sensor logs with ``flow_labels.feather`` (one log, or a folder of logs):
  the first two sweeps of each, both in their own ego frame; scored as the AV2 challenge does
  (:func:`meteornet.data.real.argoverse2_flow.av2_flow_metrics`: non-ground points within 50 m,
  EPE3D, Acc(0.05), Acc(0.1), the three-way EPE) and with the literature's Acc3DS / Acc3DR /
  Outliers3D on the same points.
* ``semantickitti``: SemanticKITTI sequences (``velodyne/``, ``labels/``, ``poses.txt``,
  ``calib.txt``) for a segmentation network, its ids mapped to the network's classes
  (:mod:`meteornet.data.real.semantickitti`, :mod:`meteornet.engine.real_seg`).
* ``kitti-sf``: KITTI LiDAR scene-flow pairs as the weakly supervised rigid scene-flow work
  (Gojcic et al., CVPR 2021) distributes them: one ``.npz`` per scene with ``pc1 (N1, 3)``,
  ``pc2 (N2, 3)``, ``flow (N1, 3)`` (metres), ``sem_label_s (N1,)``, ``pose_s (4, 4)``, in camera
  axes (x right, y up, z forward; the road near y = -1.7 m), the camera's field of view only;
  the ground removed (y > -1.4 m) in both clouds, as that work scores them. The clouds are turned
  into the sensor axes the networks take (x forward, y left, z up).

The network runs as :mod:`meteornet.engine.extent` says (in tiles of its trained extent where a
scan spans far more); a point of a tile that was not run gets zero flow (counted). Zero flow is
scored beside it, and for AV2 the exact ego motion (what knowing the ego motion alone gives).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

#: camera axes (x right, y up, z forward) -> sensor axes (x forward, y left, z up)
CAMERA_TO_SENSOR = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: the ground cut of the KITTI LiDAR pairs (camera axes: y up, metres)
KITTI_SF_GROUND_Y = -1.4


FORMATS = ("av2", "kitti-sf", "semantickitti")


def detect(path: str | os.PathLike) -> str:
    """``av2``, ``kitti-sf`` or ``semantickitti`` for the labelled data at ``path`` (see the module doc)."""
    from ..data.real.semantickitti import sequence_folders

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"--labelled {p} does not exist")
    if av2_logs(p):
        return "av2"
    if kitti_sf_files(p):
        return "kitti-sf"
    if sequence_folders(p):
        return "semantickitti"
    raise ValueError(f"{p} holds no labelled scans meteornet reads: an Argoverse 2 log (sensors/lidar/*.feather with "
                     "flow_labels.feather) or a folder of them, KITTI LiDAR scene-flow pairs (*.npz with pc1, pc2, "
                     "flow), or SemanticKITTI sequences (velodyne/*.bin with labels/*.label)")


def av2_logs(p: Path) -> list[Path]:
    if (p / "flow_labels.feather").is_file():
        return [p]
    return sorted(d for d in p.iterdir() if d.is_dir() and (d / "flow_labels.feather").is_file()) if p.is_dir() else []


def kitti_sf_files(p: Path) -> list[Path]:
    files = [p] if p.is_file() else sorted(p.glob("*.npz")) if p.is_dir() else []
    out = []
    for f in files:
        if f.suffix.lower() != ".npz":
            continue
        with np.load(f, allow_pickle=False) as z:
            if {"pc1", "pc2", "flow"} <= set(z.files):
                out.append(f)
    return out


def read_kitti_sf(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pc1, pc2, flow)`` of one KITTI LiDAR pair in sensor axes, the ground removed."""
    with np.load(path, allow_pickle=False) as z:
        pc1, pc2, flow = (np.asarray(z[k], dtype=np.float64) for k in ("pc1", "pc2", "flow"))
    if pc1.ndim != 2 or pc1.shape[1] != 3 or flow.shape != pc1.shape or pc2.ndim != 2 or pc2.shape[1] != 3:
        raise ValueError(f"{path}: pc1 {pc1.shape}, pc2 {pc2.shape} and flow {flow.shape} must be (N, 3), flow as pc1")
    keep1, keep2 = pc1[:, 1] > KITTI_SF_GROUND_Y, pc2[:, 1] > KITTI_SF_GROUND_Y
    if keep1.sum() < 2 or keep2.sum() < 2:
        raise ValueError(f"{path}: fewer than 2 points above the ground cut (y > {KITTI_SF_GROUND_Y} m, camera axes: y up)")
    to = CAMERA_TO_SENSOR.T
    return ((pc1[keep1] @ to).astype(np.float32), (pc2[keep2] @ to).astype(np.float32),
            (flow[keep1] @ to).astype(np.float32))


def network_flow(loaded: Any, p1: np.ndarray, p2: np.ndarray, rng: np.random.Generator, *, tiling: str = "auto",
                 ignore_extent: bool = False, names: dict[str, str] | None = None,
                 features: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """The flow of every point of ``p1`` towards ``p2`` by a two-frame network (``loaded``: a
    :class:`meteornet.engine.predict._Loaded`), run whole or in tiles; points of tiles not run get
    zero flow. Also how it ran (``note``, ``tiles``, ``tiles_skipped``, ``unscored``)."""
    from .extent import PYTHON_NAMES, plan, run_tiles
    from .predict import _two_frame_flow

    frames = [p1, p2] if features is None else [np.concatenate([p, f[:, None]], 1) for p, f in zip((p1, p2), features)]
    frames = [np.ascontiguousarray(f, dtype=np.float32) for f in frames]
    motion = None
    if loaded.ego_removed:  # the network sees p2 in p1's coordinates
        from .ego import flow_frames

        frames, motion = flow_frames(frames, 0)
    how = plan(frames, loaded.trained, "flow", tiling=tiling, ignore_extent=ignore_extent, what=loaded.path,
               names=names or PYTHON_NAMES)
    info: dict[str, Any] = {"note": how.note, "tiles": 0, "tiles_skipped": 0}
    if how.side is not None:
        got = run_tiles(loaded, frames, how.side, rng, reference=0)
        flow = got["flow"]
        info.update(tiles=got["tiles"], tiles_skipped=got["tiles_skipped"])
    else:
        flow = _two_frame_flow(loaded, frames[0], frames[1], rng)
    if motion is not None:
        from .ego import carried_back

        flow = carried_back(p1, flow, motion)
        info["ego_motion"] = motion
    missing = ~np.isfinite(flow).all(1)
    info["unscored"] = int(missing.sum())  # given zero flow
    flow = np.where(missing[:, None], 0.0, flow).astype(np.float32)
    return flow, info


def _literature(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    from ..metrics.flow import scene_flow_metrics

    m = None if mask is None else torch.from_numpy(mask)
    r = scene_flow_metrics(torch.from_numpy(np.asarray(pred, np.float32)), torch.from_numpy(np.asarray(gt, np.float32)), m)
    return {"epe3d": r["epe"], "acc3d_strict": r["acc_strict"], "acc3d_relax": r["acc_relaxed"], "outliers": r["outlier"],
            "count": r["count"]}


#: the row of the network's flow refined by rigid motions
REFINED = "network + refine"


def _refined(refine: bool, p1: np.ndarray, p2: np.ndarray, pred: np.ndarray, info: dict[str, Any]) -> dict[str, np.ndarray]:
    if not refine:
        return {}
    from .refine import refine_flow

    out, how = refine_flow(p1, p2, pred)
    info["refine"] = how
    return {REFINED: out}


def evaluate_labelled(checkpoint: str | os.PathLike, path: str | os.PathLike, *, fmt: str = "auto", device: str = "auto",
                      seed: int = 0, tiling: str = "auto", ignore_extent: bool = False,
                      names: dict[str, str] | None = None, refine: bool = False) -> dict[str, Any]:
    """Score ``checkpoint`` (a two-frame scene-flow network) on the labelled scans at ``path``;
    returns ``rows`` (name -> metrics: the network, with ``refine`` also the network refined by
    rigid motions (:func:`meteornet.engine.refine.refine_flow`), zero flow, for AV2 the ego
    motion), the ``format``, the ``scans`` and the notes of how the network ran."""
    from .predict import _Loaded

    fmt = detect(path) if fmt == "auto" else fmt
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r}: use auto, {', '.join(FORMATS)}")
    loaded = _Loaded(checkpoint, device, None)
    if fmt == "semantickitti":
        if refine:
            raise ValueError("refine applies to scene flow; SemanticKITTI scores segmentation")
        from .real_seg import evaluate_semantickitti

        return evaluate_semantickitti(loaded, path, seed=seed, tiling=tiling, ignore_extent=ignore_extent, names=names)
    if loaded.rc.task != "flow":
        raise ValueError(f"{checkpoint} is a {loaded.rc.task} network; these labelled scans score scene flow")
    if loaded.num_frames != 2 or loaded.chained:
        raise ValueError(f"{checkpoint} takes {loaded.num_frames} frames ({'chained' if loaded.chained else 'direct'} "
                         "grouping); a labelled pair gives two: score a two-frame direct-grouping network")
    rng = np.random.Generator(np.random.PCG64(seed))
    per: dict[str, list[dict[str, float]]] = {"network": [], **({REFINED: []} if refine else {}), "zero flow": []}
    notes, scans = [], []
    if fmt == "av2":
        from ..data.real.argoverse2_flow import av2_flow_metrics, read_av2_flow_pair

        per["ego motion only"] = []
        for log in av2_logs(Path(path)):
            pair = read_av2_flow_pair(log)
            feats = (pair.intensity1 / 255.0, pair.intensity2 / 255.0) if loaded.channels == 1 else None
            if loaded.channels > 1:
                raise ValueError(f"{checkpoint} takes {loaded.channels} feature channels; an AV2 sweep has intensity only")
            pred, info = network_flow(loaded, pair.points1, pair.points2, rng, tiling=tiling, ignore_extent=ignore_extent,
                                      names=names, features=feats)
            m = pair.eval_mask()
            flows = {"network": pred, **_refined(refine, pair.points1, pair.points2, pred, info),
                     "zero flow": np.zeros_like(pair.flow), "ego motion only": pair.ego_flow()}
            for name, f in flows.items():
                per[name].append({**av2_flow_metrics(f, pair), **{k: v for k, v in _literature(f, pair.flow, m).items()
                                                                  if k in ("acc3d_strict", "acc3d_relax", "outliers")}})
            scans.append(log.name)
            notes.append(info)
    else:
        if loaded.channels:
            raise ValueError(f"{checkpoint} takes {loaded.channels} feature channel(s); KITTI LiDAR pairs hold xyz only")
        for f in kitti_sf_files(Path(path)):
            p1, p2, gt = read_kitti_sf(f)
            pred, info = network_flow(loaded, p1, p2, rng, tiling=tiling, ignore_extent=ignore_extent, names=names)
            per["network"].append(_literature(pred, gt))
            for name, f in _refined(refine, p1, p2, pred, info).items():
                per[name].append(_literature(f, gt))
            per["zero flow"].append(_literature(np.zeros_like(gt), gt))
            scans.append(f.name)
            notes.append(info)
    rows = {name: {k: float(np.nanmean([r[k] for r in rs])) for k in rs[0]} for name, rs in per.items()}
    return {"format": fmt, "scans": scans, "rows": rows, "runs": notes, "per_scan": per}
