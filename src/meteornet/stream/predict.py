"""``meteornet predict --stream``: a recording's frames pushed one by one through
:class:`meteornet.stream.Stream`, an output per window, carried back to every point of the frame.

A frame that cannot be read or holds no valid point is skipped with a note and the window starts
again after it (``strict``: stop instead). The output is a ``.npz`` (written whole, atomically, at
the end, or at Ctrl-C with the windows finished so far and ``complete = False``) or a folder that
receives one file per window as it is done (``.npz``, or a ``.ply`` with the labels' class colours
or the flow), each atomically, and ``index.npz`` at the end: a killed stream keeps every window it
finished.
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ..engine.carry import flow_at, nearest_index
from ..engine.predict import _Loaded
from ..utils.atomic import atomic_savez
from .icp_windows import ICP_RULE, aligned_window, ego_window


class StreamInterrupted(KeyboardInterrupt):
    """Ctrl-C during a stream: what was finished is written; ``str()`` says where."""


def _to_all_points(out, frame_points: np.ndarray, device: torch.device) -> np.ndarray:
    """The window's per-point output at every point of its frame: segmentation labels of the
    nearest point the network saw, scene flow by inverse-distance weighting of the 3 nearest
    (as ``meteornet predict`` does)."""
    seen = out.points.unsqueeze(0).to(device)
    if out.labels is not None:
        return out.labels.to(device)[nearest_index(frame_points, seen)].cpu().numpy()
    return flow_at(frame_points, seen, out.output.unsqueeze(0).to(device))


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


class _Writer:
    """Where the windows go: one ``.npz`` at the end (``output`` ends in .npz), a folder of one
    file per window as each is done (``frame_format`` npz or ply), or nowhere (None)."""

    def __init__(self, output: str | os.PathLike | None, frame_format: str, classes: list[str] | None):
        if frame_format not in ("npz", "ply"):
            raise ValueError(f"frame_format must be 'npz' or 'ply', got {frame_format!r}")
        self.path = None if output is None else Path(output)
        self.folder = self.path is not None and self.path.suffix.lower() != ".npz"
        if frame_format == "ply" and not self.folder:
            raise ValueError(f"{output}: per-frame .ply files go into a folder; give a folder as the output")
        self.format, self.classes = frame_format, classes
        if self.folder:
            if self.path.is_dir() and any(self.path.iterdir()):
                raise ValueError(f"{output} holds files already: give a new or empty folder (nothing is overwritten)")
            if self.path.exists() and not self.path.is_dir():
                raise ValueError(f"{output} is a file: give a .npz, or a folder for one file per window")
            self.path.mkdir(parents=True, exist_ok=True)

    def window(self, i: int, arrays: dict[str, np.ndarray]) -> None:
        if not self.folder:
            return
        if self.format == "npz":
            atomic_savez(self.path / f"{i:06d}.npz", **arrays)
            return
        from ..data.formats.point_files import write_ply
        from ..show import class_colours

        if "labels" in arrays:
            rgb = class_colours(arrays["labels"]).astype(np.uint8)
            notes = tuple(f"class {k} {n}" for k, n in enumerate(self.classes or ()))
            write_ply(self.path / f"{i:06d}.ply", arrays["points"], ("label: the predicted class of each point", *notes),
                      label=arrays["labels"], red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
        elif "flow" in arrays:
            write_ply(self.path / f"{i:06d}.ply", arrays["points"], ("flow: the predicted scene flow of each point",),
                      flow=arrays["flow"])
        else:
            raise ValueError("per-frame .ply files hold points: a classifier's windows have none; write .npz")

    def finish(self, result: dict[str, np.ndarray], summary: dict[str, np.ndarray]) -> None:
        if self.path is None:
            return
        if self.folder:
            atomic_savez(self.path / "index.npz", **summary)
        else:
            atomic_savez(self.path, **result, **summary)


def predict_stream(checkpoint: str | os.PathLike, source: str | os.PathLike, output: str | os.PathLike | None, *,
                   topic: str | None = None, num_points: int | None = None, device: str = "auto", seed: int = 0,
                   limit: int | None = None, layout: str | None = None, metadata: str | os.PathLike | None = None,
                   keep_invalid: bool = False, normalize_intensity: bool = False,
                   icp_backward_flow: bool = False, tiling: str = "auto", ignore_extent: bool = False,
                   names: dict[str, str] | None = None, pattern: str | None = None, strict: bool = False,
                   frame_format: str = "npz", on_note: Callable[[str], None] | None = None,
                   refine: bool = False) -> dict[str, Any]:
    """Push the frames of a recording (:func:`meteornet.sources.open_source`: a folder of frames,
    a ROS bag, an MCAP, OSF or pcap file, an Argoverse 2 log) one by one through
    :class:`meteornet.stream.Stream` and write, for every full window, the output at *every*
    point of the frame it belongs to (after the invalid-point policy): segmentation
    ``labels_<i>`` / ``points_<i>`` (the newest frame; labels of the nearest point the network
    saw), scene flow ``flow_<i>`` / ``points_<i>`` (the reference frame; 3-NN inverse-distance
    weighting), classification ``logits_<i>``; ``class_names`` of a segmentation or
    classification run; ``frames`` and ``timestamps`` of the windows (``time_source``: the file
    they came from (a folder: ``times.txt``, the file names), ``recording``, or ``frame_index``
    where the recording has none and ``timestamps`` holds the frame indices; the notes say
    which); ``skipped_frames`` and ``complete``. Each frame is resampled once to the network's
    points per frame. A chained-flow network gets each frame's backward flow estimated by ICP (a
    sensor gives none): if trained so (``data.backward_flow: icp``) or with
    ``icp_backward_flow``. ``layout`` / ``metadata`` / ``keep_invalid`` / ``normalize_intensity`` /
    ``pattern``: see :func:`meteornet.sources.open_source`. ``output``: a ``.npz``, a folder (one
    file per window, ``frame_format`` npz or ply, and ``index.npz``; see the module doc) or None
    (the arrays are in the returned ``result``). A bad frame is skipped (``strict``: raised);
    ``on_note`` hears each skip as it happens. ``tiling`` / ``ignore_extent`` / ``names``: as
    :func:`meteornet.engine.predict.predict`, decided on the first frame; in tiles every window
    runs whole again (no per-frame reuse). ``refine`` (two-frame scene-flow networks): each window's
    flow refined by rigid motions measured on its two frames (``flow_<i>``; the network's own
    ``flow_network_<i>``; :func:`meteornet.engine.refine.refine_flow`)."""
    from ..data.registry import class_names
    from ..engine.extent import PYTHON_NAMES, plan
    from ..sources import open_source
    from . import Stream

    say = names or PYTHON_NAMES
    main = _Loaded(checkpoint, device, num_points)
    if refine:
        from ..engine.refine import check_refinable

        check_refinable(main.task.name, main.num_frames, str(checkpoint))
    icp = main.chained and (icp_backward_flow or main.rc.data.backward_flow == "icp")
    if main.chained and not icp:
        raise ValueError(f"{checkpoint} uses chained-flow grouping on given backward flows; a recording gives points "
                         "only: stream it with --icp-backward-flow (ICP estimates them), or a direct-grouping model")
    if icp_backward_flow and not main.chained:
        raise ValueError(f"{checkpoint} uses direct grouping: it takes no backward flow (--icp-backward-flow)")
    if main.channels > 1:
        raise ValueError(f"{checkpoint} takes {main.channels} feature channels per point; a recording gives at most "
                         "intensity (1 channel)")
    classes = class_names(main.rc.data.name) if main.task.name != "flow" else None
    writer = _Writer(output, frame_format, classes)
    src = open_source(source, topic, layout=layout, metadata=metadata, keep_invalid=keep_invalid,
                      normalize_intensity=normalize_intensity, names=names, pattern=pattern,
                      bad_frames="raise" if strict else "skip")
    stream = Stream(main.model, device=main.device, num_points=main.num_points, seed=seed,  # resamples each frame once
                    backward_flow="icp" if icp else "given")
    result: dict[str, np.ndarray] = {}
    frames, stamps, notes, skipped = [], [], [], []
    recent: deque = deque(maxlen=main.num_frames)  # (index, all points) of the window's frames
    tiled: deque = deque(maxlen=main.num_frames)  # in tiles: (points + features, backward flow) of the window
    steps: deque = deque(maxlen=max(1, main.num_frames - 1))  # ICP's motion of each frame onto the next
    how, rng = None, np.random.Generator(np.random.PCG64(seed))

    def summary(complete: bool) -> dict[str, np.ndarray]:
        out = {"frames": np.array(frames, dtype=np.int64), "skipped_frames": np.array([k for k, _ in skipped], np.int64),
               "complete": np.asarray(complete)}
        if how is not None and how.side is not None:
            out["tile_side_m"] = np.asarray(how.side)
        if any(t is None for t in stamps):  # e.g. a folder of frames without times.txt
            out["timestamps"], out["time_source"] = np.array(frames, dtype=np.float64), np.array("frame_index")
        else:
            where = getattr(src, "time_source", None)
            out["timestamps"], out["time_source"] = np.array(stamps, dtype=np.float64), np.array(where or "recording")
        if classes is not None:
            out["class_names"] = np.array(classes)
        return out

    try:
        for fr in _quietly(src, limit):
            if fr.problem is not None:  # skipped; the window starts again after it
                skipped.append((fr.index, fr.problem))
                if on_note is not None:
                    on_note(f"frame {fr.index} skipped: {fr.problem}; the window starts again after it")
                stream.reset()
                recent.clear()
                tiled.clear()
                steps.clear()
                continue
            if not np.isfinite(fr.points).all():  # kept by keep_invalid: the network cannot take them
                raise ValueError(f"{source}: frame {fr.index} holds NaN or inf coordinates (kept by {say['keep_invalid']})")
            feats = None
            if main.channels:
                if fr.intensity is None:
                    raise ValueError(f"{checkpoint} takes 1 feature channel (intensity); frame {fr.index} of {source} "
                                     "has none")
                feats = fr.intensity[:, None]
            if how is None:
                how = plan([fr.points], main.trained, main.task.name, tiling=tiling,
                           ignore_extent=ignore_extent, what=str(checkpoint), names=say)
                if how.note:
                    notes.append(how.note)
            recent.append((fr.index, fr.points))
            got = (ego_window(main, fr, feats, tiled, steps, recent, how.side, rng) if main.ego_removed else
                   aligned_window(main, fr, feats, tiled, steps, how.side, rng) if main.aligns else
                   _tiled_window(main, fr, feats, tiled, recent, how.side, rng, icp) if how.side is not None else
                   _streamed_window(main, stream, fr, feats, recent))
            if got is None:
                continue
            if refine:
                got = _refined_window(got, recent, main.reference)
            writer.window(fr.index, got)
            if not writer.folder:  # a folder holds them on disk; memory stays flat over a long recording
                result.update({f"{k}_{fr.index}": v for k, v in got.items()})
            frames.append(fr.index)
            stamps.append(fr.timestamp)
    except KeyboardInterrupt:
        if output is None or not frames:
            raise
        writer.finish(result, summary(False))
        raise StreamInterrupted(f"interrupted; the {len(frames)} window(s) finished are written to {output} "
                                "(complete = False)") from None
    if not frames:
        raise ValueError(f"{source}: fewer frames than the {main.num_frames} of one window"
                         + (f" ({len(skipped)} skipped)" if skipped else ""))
    summ = summary(True)
    notes += [n for n in (src.note(),) if n]  # the invalid points, said once
    if skipped:
        notes.append(f"{len(skipped)} bad frame(s) skipped ({', '.join(str(k) for k, _ in skipped[:10])}"
                     f"{', ...' if len(skipped) > 10 else ''}; skipped_frames in the output); the window started again "
                     "after each")
    if str(summ["time_source"]) == "frame_index":
        notes.append(f"{source} has no timestamps (a folder of frames needs a times.txt, or files named by their "
                     "timestamps): the output's timestamps are frame indices (time_source = 'frame_index')")
    elif getattr(src, "time_source", None):
        notes.append(f"timestamps from {src.time_source}")
    writer.finish(result, summ)
    result.update(summ)
    tiles = "" if how is None or how.side is None else f" in tiles of {how.side:.3g} m"
    if main.ego_removed or main.aligns:
        rule = f"none: {ICP_RULE['flow' if main.ego_removed else 'seg']}, the network run on the window{tiles}"
    else:
        rule = stream.rule if not tiles else f"none: every window{tiles}"
    return {"windows": len(frames), "output": None if output is None else str(output), "rule": rule,
            "notes": notes, "result": result, "skipped": skipped}


def _refined_window(got: dict[str, np.ndarray], recent: deque, ref: int) -> dict[str, np.ndarray]:
    """A two-frame window's flow refined towards its other frame; the network's kept as
    ``flow_network``."""
    from ..engine.refine import refine_flow

    flow, _ = refine_flow(recent[ref][1], recent[1 - ref][1], got["flow"])
    return {**got, "flow": flow, "flow_network": got["flow"]}


def _streamed_window(main: _Loaded, stream, fr, feats, recent: deque) -> dict[str, np.ndarray] | None:
    """The frame pushed into the stream; its window's output at every point (None until full)."""
    out = stream.push(fr.points, features=feats, timestamp=fr.timestamp)
    if out is None:
        return None
    if out.labels is None and out.reference is None:
        return {"logits": out.output.cpu().numpy()}
    k = len(recent) - 1 if out.labels is not None else out.reference
    idx, pts = recent[k]
    key = "labels" if out.labels is not None else "flow"
    got = {key: _to_all_points(out, pts, main.device), "points": np.ascontiguousarray(pts)}
    if key == "flow":
        got["reference"] = np.asarray(idx)
    return got


def _tiled_window(main: _Loaded, fr, feats, tiled: deque, recent: deque, side: float, rng: np.random.Generator,
                  icp: bool) -> dict[str, np.ndarray] | None:
    """The frame added to the window; the window run whole in tiles of ``side`` m (None until full)."""
    from ..engine.extent import run_tiles
    from ..engine.predict import _rigid_backward_flow

    T = main.num_frames
    pf = fr.points if feats is None else np.concatenate([fr.points, feats], 1)
    bf = None
    if main.chained:
        bf = (_rigid_backward_flow(fr.points, tiled[-1][0][:, :3]) if icp and tiled else
              np.zeros((len(fr.points), 3), np.float32))
    tiled.append((pf.astype(np.float32), bf))
    if len(tiled) < T:
        return None
    ref = main.reference
    got = run_tiles(main, [a for a, _ in tiled], side, rng, reference=ref,
                    backward_flow=[b for _, b in tiled] if main.chained else None)
    seg = main.task.name == "seg"
    k = len(recent) - 1 if seg else ref
    idx, pts = recent[k]
    out = {"labels": got["labels"][k]} if seg else {"flow": got["flow"], "reference": np.asarray(idx)}
    out.update(points=np.ascontiguousarray(pts), tiles=np.asarray([got["tiles"], got["tiles_skipped"]]))
    return out
