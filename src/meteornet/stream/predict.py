"""``meteornet predict --stream``: a recording's frames pushed one by one through
:class:`meteornet.stream.Stream`, an output per window, carried back to every point of the frame."""

from __future__ import annotations

import os
from collections import deque
from typing import Any

import numpy as np
import torch

from .. import ops
from ..engine.predict import _Loaded
from ..utils.atomic import atomic_savez


def _to_all_points(out, frame_points: np.ndarray, device: torch.device) -> np.ndarray:
    """The window's per-point output at every point of its frame: segmentation labels of the
    nearest point the network saw, scene flow by inverse-distance weighting of the 3 nearest
    (as ``meteornet predict`` does)."""
    q = torch.from_numpy(np.ascontiguousarray(frame_points, dtype=np.float32)).unsqueeze(0).to(device)
    seen = out.points.unsqueeze(0).to(device)
    with torch.no_grad():
        if out.labels is not None:
            nn1 = ops.knn(q, seen, 1).idx[0, :, 0]
            return out.labels.to(device)[nn1].cpu().numpy()
        flow = ops.idw_interpolate(q, seen, out.output.unsqueeze(0).to(device), k=min(3, seen.shape[1]))[0]
    return flow.cpu().numpy().astype(np.float32)


def _quietly(src, limit: int | None):
    """The frames of ``src`` (up to ``limit``) without its invalid-point warning, which
    :func:`predict_stream` returns among its notes instead."""
    import warnings

    from ..sources import InvalidPointsWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InvalidPointsWarning)
        for fr in src:
            if limit is not None and fr.index >= limit:
                return
            yield fr


def predict_stream(checkpoint: str | os.PathLike, source: str | os.PathLike, output: str | os.PathLike | None, *,
                   topic: str | None = None, num_points: int | None = None, device: str = "auto", seed: int = 0,
                   limit: int | None = None, layout: str | None = None, metadata: str | os.PathLike | None = None,
                   keep_invalid: bool = False, normalize_intensity: bool = False,
                   icp_backward_flow: bool = False, tiling: str = "auto", ignore_extent: bool = False,
                   names: dict[str, str] | None = None) -> dict[str, Any]:
    """Push the frames of a recording (:func:`meteornet.sources.open_source`: a folder of frames,
    a ROS bag, an MCAP, OSF or pcap file, an Argoverse 2 log) one by one through
    :class:`meteornet.stream.Stream` and write, for every full window, the output at *every*
    point of the frame it belongs to (after the invalid-point policy): segmentation
    ``labels_<i>`` / ``points_<i>`` (the newest frame; labels of the nearest point the network
    saw), scene flow ``flow_<i>`` / ``points_<i>`` (the reference frame; 3-NN inverse-distance
    weighting), classification ``logits_<i>``; ``class_names`` of a segmentation or
    classification run; ``frames`` and ``timestamps`` of the windows (``time_source``:
    ``recording``, or ``frame_index`` where the recording has no timestamps and ``timestamps``
    holds the frame indices; the returned ``notes`` then say so). Each frame is resampled once
    to the network's points per frame. A chained-flow network gets each frame's backward flow
    estimated by ICP (a sensor gives none): if trained so (``data.backward_flow: icp``) or with
    ``icp_backward_flow``. ``layout`` / ``metadata`` / ``keep_invalid`` / ``normalize_intensity``: see
    :func:`meteornet.sources.open_source`. ``output`` None: nothing written; the arrays are in
    the returned ``result``. ``tiling`` / ``ignore_extent`` / ``names``: as :func:`meteornet.engine.predict.predict`,
    decided on the first frame; in tiles every window runs whole again (no per-frame reuse)."""
    from ..data.registry import class_names
    from ..sources import open_source
    from . import Stream

    main = _Loaded(checkpoint, device, num_points)
    icp = main.chained and (icp_backward_flow or main.rc.data.backward_flow == "icp")
    if main.chained and not icp:
        raise ValueError(f"{checkpoint} uses chained-flow grouping on given backward flows; a recording gives points "
                         "only: stream it with --icp-backward-flow (ICP estimates them), or a direct-grouping model")
    if icp_backward_flow and not main.chained:
        raise ValueError(f"{checkpoint} uses direct grouping: it takes no backward flow (--icp-backward-flow)")
    if main.channels > 1:
        raise ValueError(f"{checkpoint} takes {main.channels} feature channels per point; a recording gives at most "
                         "intensity (1 channel)")
    src = open_source(source, topic, layout=layout, metadata=metadata, keep_invalid=keep_invalid,
                      normalize_intensity=normalize_intensity)
    stream = Stream(main.model, device=main.device, num_points=main.num_points, seed=seed,  # resamples each frame once
                    backward_flow="icp" if icp else "given")
    from ..engine.extent import PYTHON_NAMES, plan, recorded_inputs, run_tiles
    from ..engine.predict import _rigid_backward_flow

    result: dict[str, np.ndarray] = {}
    frames, stamps, notes = [], [], []
    recent: deque = deque(maxlen=main.num_frames)  # (index, all points) of the window's frames
    tiled: deque = deque(maxlen=main.num_frames)  # in tiles: (points + features, backward flow) of the window
    how, rng = None, np.random.Generator(np.random.PCG64(seed))
    T = main.num_frames
    ref = (main.model.reference_index(T) if hasattr(main.model, "reference_index") else T - 2)
    for fr in _quietly(src, limit):
        if len(fr.points) == 0:
            raise ValueError(f"{source}: frame {fr.index} (timestamp {fr.timestamp}) holds no valid points")
        if not np.isfinite(fr.points).all():  # kept by keep_invalid=True: the network cannot take them
            raise ValueError(f"{source}: frame {fr.index} holds NaN or inf coordinates (kept by keep_invalid)")
        feats = None
        if main.channels:
            if fr.intensity is None:
                raise ValueError(f"{checkpoint} takes 1 feature channel (intensity); frame {fr.index} of {source} has none")
            feats = fr.intensity[:, None]
        if how is None:
            how = plan([fr.points], recorded_inputs(main.loaded_run), main.task.name, tiling=tiling,
                       ignore_extent=ignore_extent, what=str(checkpoint), names=names or PYTHON_NAMES)
            if how.note:
                notes.append(how.note)
        recent.append((fr.index, fr.points))
        i = fr.index
        if how.side is not None:  # tiles of the trained extent, each window whole
            pf = fr.points if feats is None else np.concatenate([fr.points, feats], 1)
            bf = (_rigid_backward_flow(fr.points, tiled[-1][0][:, :3]) if icp and tiled else
                  np.zeros((len(fr.points), 3), np.float32)) if main.chained else None
            tiled.append((pf.astype(np.float32), bf))
            if len(tiled) < T:
                continue
            got = run_tiles(main, [a for a, _ in tiled], how.side, rng, reference=ref,
                            backward_flow=[b for _, b in tiled] if main.chained else None)
            k = len(recent) - 1 if main.task.name == "seg" else ref
            idx, pts = recent[k]
            if main.task.name == "seg":
                result[f"labels_{i}"] = got["labels"][k]
            else:
                result[f"flow_{i}"], result[f"reference_{i}"] = got["flow"], np.asarray(idx)
            result[f"points_{i}"] = np.ascontiguousarray(pts)
            result[f"tiles_{i}"] = np.asarray([got["tiles"], got["tiles_skipped"]])
            frames.append(i)
            stamps.append(fr.timestamp)
            continue
        out = stream.push(fr.points, features=feats, timestamp=fr.timestamp)
        if out is None:
            continue
        if out.labels is not None or out.reference is not None:
            k = len(recent) - 1 if out.labels is not None else out.reference
            idx, pts = recent[k]
            key = "labels" if out.labels is not None else "flow"
            result[f"{key}_{i}"] = _to_all_points(out, pts, main.device)
            result[f"points_{i}"] = np.ascontiguousarray(pts)
            if key == "flow":
                result[f"reference_{i}"] = np.asarray(idx)
        else:
            result[f"logits_{i}"] = out.output.cpu().numpy()
        frames.append(i)
        stamps.append(fr.timestamp)
    if not frames:
        raise ValueError(f"{source}: fewer frames than the {main.num_frames} of one window")
    result["frames"] = np.array(frames)
    if how is not None and how.side is not None:
        result["tile_side_m"] = np.asarray(how.side)
    notes += [n for n in (src.note(),) if n]  # the invalid points, said once
    if any(t is None for t in stamps):  # e.g. a folder of frames without times.txt
        result["timestamps"] = np.array(frames, dtype=np.float64)
        result["time_source"] = np.array("frame_index")
        notes.append(f"{source} has no timestamps (a folder of frames needs a times.txt): the output's timestamps are "
                     "frame indices (time_source = 'frame_index')")
    else:
        result["timestamps"] = np.array(stamps, dtype=np.float64)
        result["time_source"] = np.array("recording")
    names = class_names(main.rc.data.name) if main.task.name != "flow" else None
    if names is not None:
        result["class_names"] = np.array(names)
    if output is not None:
        atomic_savez(output, **result)
    rule = stream.rule if how is None or how.side is None else f"none: every window in tiles of {how.side:.3g} m"
    return {"windows": len(frames), "output": None if output is None else str(output), "rule": rule,
            "notes": notes, "result": result}
