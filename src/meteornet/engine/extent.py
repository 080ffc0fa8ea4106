"""What a network was trained on, and running it the same way on a user's frames.

A network trained on 6 x 6 m scenes of 512 points answers nonsense when a 400 m-wide LiDAR sweep
is squeezed into 512 points. Training records the inputs it saw (:func:`training_inputs`: points
per frame and the span of a frame in x and y, in the checkpoint); ``meteornet predict``,
``predict --stream`` and ``show`` compare a user's frames with it (:func:`plan`) and, where they
span far more than the training frames, run the network on tiles of the trained extent
(:func:`run_tiles`): each tile's points of every frame resampled to the trained points per frame,
the output carried back to every point of the tile. Frames far larger with tiling off are refused
by name (``ignore_extent`` runs them whole all the same); frames far smaller run whole, with a note
(a crop of a training-like scene is in its distribution; a different unit is not).

A frame's span is robust: the 1st to 99th percentile of its valid points' x and y (one stray
return 300 m away does not make a street 300 m wide).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from ..sources import base as _sources

#: an input whose span differs from the training frames' by more than this factor: tiles or a
#: refusal (larger), a note (smaller)
FAR = 2.0
#: training items measured at the start of a run (for a checkpoint that did not record them, the
#: generated items remade)
SAMPLE_ITEMS = 4
#: a tile with fewer valid points in any frame is not run: its points get -1 / NaN (counted)
MIN_TILE_POINTS = 16
#: tiles run in one forward pass
TILE_BATCH = 8

#: the option names the messages give (with the readers', :mod:`meteornet.sources.base`): the CLI passes its own
PYTHON_NAMES = {"tiling": "tiling=", "ignore": "ignore_extent=True", **_sources.PYTHON_NAMES}
CLI_NAMES = {"tiling": "--tiling ", "ignore": "--ignore-extent", "stream": "--stream", "sequence": "--sequence",
             **_sources.CLI_NAMES}


def frame_span(xyz: np.ndarray) -> np.ndarray:
    """The span (m) of a frame's points in x and y: 99th minus 1st percentile."""
    q = np.percentile(np.asarray(xyz, dtype=np.float64)[:, :2], [1, 99], axis=0)
    return q[1] - q[0]


def training_inputs(dataset: Any, count: int = SAMPLE_ITEMS) -> dict[str, Any]:
    """Points per frame and the median frame span ``span_m`` (x, y) of ``count`` items spread over
    ``dataset`` (items with ``points (T, N, 3)``); stored in the checkpoints of a run."""
    from ..sources import invalid_mask

    n = len(dataset)
    idx = np.unique(np.linspace(0, n - 1, min(count, n)).round().astype(int))
    spans, counts = [], []
    for i in idx:
        pts = dataset[int(i)]["points"]
        arr = (pts.numpy() if isinstance(pts, torch.Tensor) else np.asarray(pts)).reshape(-1, pts.shape[-2], pts.shape[-1])
        for f in arr:
            f = f[~invalid_mask(f[:, :3])]
            if len(f) >= 2:
                spans.append(frame_span(f))
                counts.append(len(f))
    if not spans:
        raise ValueError("the training items hold no frame with valid points")
    return {"points_per_frame": int(np.median(counts)), "span_m": [round(float(s), 4) for s in np.median(spans, 0)],
            "items": len(idx)}


def recorded_inputs(run: Any) -> dict[str, Any] | None:
    """What ``run`` (a :class:`meteornet.engine.run.Run`) was trained on: as its checkpoint
    recorded it; for an older checkpoint of generated data, measured on two of its training items
    made again; else None (a prepared dataset's folder is not at hand)."""
    rec = (run.state.get("extra") or {}).get("inputs")
    if rec:
        return {**rec, "source": "checkpoint"}
    if run.rc.data.root:
        return None
    from ..data.registry import build_dataset

    one = dataclasses.replace(run.rc.data, cache="none", train_size=2)
    return {**training_inputs(build_dataset(one, "train", run.rc.num_frames), 2), "source": "training items remade"}


@dataclasses.dataclass
class Plan:
    """How to run a network on frames: whole (``side`` None) or in square tiles of ``side`` m;
    ``note``: one line for the user (None when the frames look like the training frames)."""

    side: float | None
    note: str | None
    input_span: tuple[float, float] | None = None


def _spans(s) -> str:
    return f"{s[0]:.3g} x {s[1]:.3g} m"


def plan(frames: list[np.ndarray], trained: dict[str, Any] | None, task: str, *, tiling: str = "auto",
         ignore_extent: bool = False, what: str = "the checkpoint", names: dict[str, str] = PYTHON_NAMES) -> Plan:
    """Whole frames or tiles, for ``frames`` (valid points, ``(N, 3+)``) and the network's
    ``trained`` inputs (:func:`recorded_inputs`). ``tiling``: ``auto`` (tiles where the frames span
    more than :data:`FAR` times the training frames), ``on`` (always tiles) or ``off`` (never: such
    frames are refused); ``ignore_extent``: whole frames, never refused (unless ``tiling`` is ``on``)."""
    if tiling not in ("auto", "on", "off"):
        raise ValueError(f"{names['tiling']}{tiling!r}: use auto, on or off")
    if trained is None:
        if tiling == "on":
            raise ValueError(f"{names['tiling']}on: {what} does not record the extent it was trained on "
                             "(a run of a prepared dataset trained before it was recorded), so tiles have no size")
        return Plan(None, f"{what} does not record the extent it was trained on: the frames are run whole")
    span = np.median([frame_span(f) for f in frames if len(f) >= 2], axis=0)
    t_span, n = np.asarray(trained["span_m"], dtype=np.float64), int(trained["points_per_frame"])
    ratio = float(np.max(span) / max(float(np.max(t_span)), 1e-9))  # the larger spans: a scene turned 90 degrees is the same
    side = float(np.max(t_span))
    said = (f"the frames span {_spans(span)}; {what} was trained on frames of {_spans(t_span)} "
            f"({n} points each)")
    inp = (float(span[0]), float(span[1]))
    if tiling == "on" or (tiling == "auto" and ratio > FAR and not ignore_extent):
        if task == "cls":
            raise ValueError(f"{said}: a classifier labels a whole sequence and cannot run in tiles; crop the frames to "
                             f"the trained extent, or pass {names['ignore']} to run them whole all the same")
        return Plan(side, f"{said}: run in tiles of {side:.3g} x {side:.3g} m, each resampled to {n} points per frame", inp)
    if ratio > FAR:
        if ignore_extent:
            return Plan(None, f"{said}: run whole all the same ({names['ignore']}); the answer is outside the "
                              "network's training distribution", inp)
        raise ValueError(f"{said}: squeezed whole into {n} points they are outside the network's training "
                         f"distribution; run it in tiles of the trained extent ({names['tiling']}auto, the default), "
                         f"or pass {names['ignore']} to run them whole all the same")
    if ratio < 1 / FAR:  # a crop of such a scene (a short range, a camera's view) is no reason to refuse
        return Plan(None, f"{said}: run whole, at {ratio:.2g} of the trained span (a crop of such a scene is fine; "
                          "a different scale or unit would not be)", inp)
    return Plan(None, None, inp)


def tile_cells(xy: np.ndarray, side: float, lo: np.ndarray, dims: tuple[int, int]) -> np.ndarray:
    """The tile of each point: ``floor((xy - lo) / side)`` clipped to the grid, as one index."""
    c = np.clip(np.floor((xy - lo) / side).astype(np.int64), 0, np.asarray(dims) - 1)
    return c[:, 0] * dims[1] + c[:, 1]


def run_tiles(loaded: Any, frames: list[np.ndarray], side: float, rng: np.random.Generator, *,
              reference: int | None = None, backward_flow: list[np.ndarray] | None = None) -> dict[str, Any]:
    """``loaded`` (a :class:`meteornet.engine.predict._Loaded`) on ``frames`` (valid points,
    ``(N_t, 3 + C)``) in square tiles of ``side`` m laid over their x and y: every frame's points of
    a tile, centred on the tile, resampled to the network's points per frame; a flow network's other
    frames also take the points within ``side / 6`` around the tile (what moves in, as the training
    frames' border had). Returns ``labels`` (one array per frame; -1 where a tile was not run) or
    ``flow`` (of frame ``reference``; NaN where not run), with ``tiles`` and ``tiles_skipped``."""
    from ..data.pipeline.sampling import resample
    from .carry import flow_at, nearest_index

    T, n, seg = len(frames), loaded.num_points, loaded.task.name == "seg"
    ref = T - 1 if seg else reference
    xy_all = np.concatenate([f[:, :2] for f in frames])
    lo = xy_all.min(0)
    dims = tuple(int(max(1, math.ceil(float(x) / side))) for x in (xy_all.max(0) - lo + 1e-9))
    margin = 0.0 if seg else side / 6
    cells = [tile_cells(f[:, :2], side, lo, dims) for f in frames]
    out_labels = [np.full(len(f), -1, np.int64) for f in frames]
    out_flow = None if seg else np.full((len(frames[ref]), 3), np.nan, np.float32)
    jobs, skipped = [], 0
    for cell in np.unique(cells[ref]):
        cx, cy = divmod(int(cell), dims[1])
        centre = lo + side * (np.array([cx, cy]) + 0.5)
        members = []
        for t, f in enumerate(frames):
            if seg or t == ref:
                members.append(np.flatnonzero(cells[t] == cell))
            else:
                members.append(np.flatnonzero(np.all(np.abs(f[:, :2] - centre) <= side / 2 + margin, axis=1)))
        if min(len(m) for m in members) < MIN_TILE_POINTS:
            skipped += 1
            continue
        jobs.append((centre, members))
    for start in range(0, len(jobs), TILE_BATCH):
        chunk = jobs[start:start + TILE_BATCH]
        picks = [[m[resample(len(m), n, rng)] for m in members] for _, members in chunk]
        shift = [np.array([c[0], c[1], 0.0], np.float32) for c, _ in chunk]
        arr = np.stack([np.stack([frames[t][p] for t, p in enumerate(pk)]) for pk in picks]).astype(np.float32)
        for b, s in enumerate(shift):
            arr[b, :, :, :3] -= s
        x = torch.from_numpy(arr).to(loaded.device)
        batch = {"points": x[..., :3].contiguous()}
        if loaded.channels:
            batch["features"] = x[..., 3:3 + loaded.channels].contiguous()
        if backward_flow is not None:
            bf = np.stack([np.stack([backward_flow[t][p] for t, p in enumerate(pk)]) for pk in picks])
            batch["backward_flow"] = torch.from_numpy(bf.astype(np.float32)).to(loaded.device)
        with torch.no_grad():
            out = loaded.task.forward(loaded.model, batch)
        for b, (_, members) in enumerate(chunk):
            seen = batch["points"][b:b + 1]
            if seg:
                for t, m in enumerate(members):
                    out_labels[t][m] = out[b, t].argmax(-1)[nearest_index(frames[t][m, :3] - shift[b], seen[:, t])].cpu().numpy()
            else:
                m = members[ref]
                out_flow[m] = flow_at(frames[ref][m, :3] - shift[b], seen[:, ref], out[b:b + 1])
    if seg:
        return {"tiles": len(jobs), "tiles_skipped": skipped, "labels": out_labels}
    return {"tiles": len(jobs), "tiles_skipped": skipped, "flow": out_flow}
