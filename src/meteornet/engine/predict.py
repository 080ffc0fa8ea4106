"""``meteornet predict``: run a trained checkpoint on point files a user brings.

Input: one file per frame, oldest first (``.npy`` ``(N, 3+)`` or an organised ``(H, W, 3+)``,
``.npz`` with ``points``, raw ``.bin`` of a known layout (KITTI's float32 x4 by default),
``.ply`` / ``.pcd`` / ``.las`` through :mod:`meteornet.data.formats.point_files` when available),
or with ``sequence`` a single ``.npy`` / ``.npz`` holding a whole sequence ``(T, N, 3)``.
Each frame is resampled to the checkpoint's points per frame (without replacement, or all
points plus a random remainder when it has fewer, as the MSRAction3D loader), the model
runs once, and the predictions are carried back to *every* input point: segmentation
labels from the nearest sampled point, flow by inverse-distance interpolation of the 3
nearest. Output: one ``.npz`` (written atomically) with the task's arrays.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any

import numpy as np
import torch

from ..config import RunConfig
from ..data.pipeline.sampling import resample
from ..utils.atomic import atomic_savez
from .carry import flow_at, nearest_index
from .run import load_run


def read_frames(paths: list[str | os.PathLike], channels: int = 0, layout: str | None = None,
                sequence: bool = False) -> list[np.ndarray]:
    """Frames ``(N_t, 3 + channels)`` float32 in the given order (see the module docstring);
    ``layout``: the columns of raw ``.bin`` files (:mod:`meteornet.data.formats.bin_layouts`)."""
    from ..data.formats.point_files import read_points

    frames: list[tuple[str, np.ndarray]] = []
    for p in paths:
        arr = read_points(p, channels, layout, sequence)
        if arr.ndim == 3:
            if len(paths) != 1:
                raise ValueError(f"{p} holds a whole sequence {arr.shape}; give it alone, not with other files")
            frames.extend((f"{p}[{t}]", a) for t, a in enumerate(arr))
        else:
            frames.append((str(p), arr))
    for src, f in frames:
        if f.shape[0] == 0:
            raise ValueError(f"{src}: the frame holds no points")
        if not valid_rows(f).any():
            raise ValueError(f"{src}: the frame holds no valid point (every point is NaN, inf or at the origin)")
    return [f for _, f in frames]


def _is_3d(path: str | os.PathLike) -> bool:
    """Whether ``path`` (an .npy / .npz) holds a 3-D array of points."""
    from ..data.formats.point_files import NPZ_KEYS

    p = str(path).lower()
    if p.endswith(".npy"):
        return np.load(path, mmap_mode="r", allow_pickle=False).ndim == 3
    if p.endswith(".npz"):
        with np.load(path, allow_pickle=False) as z:
            return any(z[k].ndim == 3 for k in NPZ_KEYS if k in z.files)
    return False


def valid_rows(f: np.ndarray) -> np.ndarray:
    """The rows of a frame ``(N, 3 + C)`` the network takes: finite, and not at exactly the
    origin (a sensor's "no return"); the policy of :mod:`meteornet.sources`."""
    from ..sources import invalid_mask

    return ~invalid_mask(f[:, :3]) & np.isfinite(f).all(axis=1)


def _points_per_frame(rc: RunConfig) -> int:
    if "num_points" in rc.data.params:
        return int(rc.data.params["num_points"])
    from ..data import registry

    one = dataclasses.replace(rc.data, cache="none", train_size=1, val_size=1, test_size=1)
    ds = registry.build_dataset(one, "test", rc.num_frames)
    return int(ds[0]["points"].shape[1])


def _in_channels(model: torch.nn.Module) -> int:
    return int(getattr(model, "in_channels", 0) or 0)


class _Loaded:
    """A checkpoint's model (eval mode, on its device), task, config and points per frame; a
    scene-flow model's ``reference`` frame (whose flow it predicts)."""

    def __init__(self, checkpoint: str | os.PathLike, device: str, num_points: int | None):
        run = load_run(checkpoint, device)
        self.loaded_run = run
        self.rc, self.model, self.device, self.task = run.rc, run.model, run.device, run.task
        self.num_frames = int(self.rc.num_frames)
        self.channels = _in_channels(self.model)
        self.num_points = num_points or _points_per_frame(self.rc)
        self.chained = getattr(self.model, "grouping", "direct") == "chained"
        self.path = str(checkpoint)
        T = self.num_frames
        self.reference = self.model.reference_index(T) if hasattr(self.model, "reference_index") else T - 2
        from .ego import aligns_frames, removes_ego

        #: trained with the ego motion removed (data.flow_ego: remove): ICP measures it on the scans
        self.ego_removed = removes_ego(self.rc)
        #: a segmentation network trained on windows in the newest frame's coordinates (ICP aligns them)
        self.aligns = aligns_frames(self.rc)
        if self.ego_removed and (self.chained or self.reference != T - 2):
            raise ValueError(f"{checkpoint}: a network trained without the ego motion (data.flow_ego: remove) runs "
                             "with direct grouping and the flow of frame T-2; this one has "
                             f"{'chained grouping' if self.chained else 'the flow of the last frame'}")

    @functools.cached_property
    def trained(self) -> dict | None:
        """The frames it was trained on (:func:`meteornet.engine.extent.recorded_inputs`), read once."""
        from .extent import recorded_inputs

        return recorded_inputs(self.loaded_run)

    def run(self, frames: list[np.ndarray], rng: np.random.Generator, backward_flow: list[np.ndarray] | None = None):
        """Resample each frame to the model's points per frame, run the model once; returns
        the output and the sampled points ``(1, T, n, 3)``."""
        n = self.num_points
        picks = [resample(len(f), n, rng) for f in frames]
        arr = torch.from_numpy(np.stack([f[i] for f, i in zip(frames, picks)])).float().unsqueeze(0).to(self.device)
        batch = {"points": arr[..., :3].contiguous()}
        if self.channels:
            batch["features"] = arr[..., 3:3 + self.channels].contiguous()
        if backward_flow is not None:
            bf = np.stack([b[i] for b, i in zip(backward_flow, picks)])
            batch["backward_flow"] = torch.from_numpy(bf).float().unsqueeze(0).to(self.device)
        with torch.no_grad():
            out = self.task.forward(self.model, batch)
        return out, batch["points"]


def _two_frame_flow(flow: _Loaded, newer: np.ndarray, older: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A two-frame scene-flow model's flow of every point of ``newer`` towards ``older`` (the
    frames given newest first, so the model's "next frame" is the previous one), carried from
    the sampled points to all points by inverse-distance weighting (k=3)."""
    out, pts = flow.run([newer, older], rng)
    return flow_at(newer, pts[:, 0], out)


def _load_flow_model(checkpoint: str | os.PathLike, device: str) -> _Loaded:
    flow = _Loaded(checkpoint, device, None)
    if flow.rc.task != "flow" or flow.num_frames != 2:
        raise ValueError(f"{checkpoint} is a {flow.rc.task} model on {flow.num_frames} frame(s); "
                         "backward flow needs a two-frame scene-flow model (task flow, num_frames 2)")
    if flow.chained:
        raise ValueError(f"{checkpoint} uses chained-flow grouping itself; give a direct-grouping two-frame flow model")
    return flow


def _rigid_backward_flow(newer: np.ndarray, older: np.ndarray) -> np.ndarray:
    """Every point of ``newer`` moved by the rigid motion ICP finds from it onto ``older`` (on their
    valid points, as ``data.backward_flow: icp`` in training), minus the point; NaN on invalid rows."""
    from ..ops.rigid import rigid_flow

    a, b = newer[valid_rows(newer[:, :3]), :3], older[valid_rows(older[:, :3]), :3]
    arr = [torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)) for x in (a, b, newer[:, :3])]
    return rigid_flow(arr[0], arr[1], points=arr[2]).numpy()


def _refined(p1: np.ndarray, p2: np.ndarray, full: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
    """The outputs of ``refine``: the valid points' flow refined towards the other frame's valid
    points (:func:`meteornet.engine.refine.refine_flow`)."""
    from .refine import refine_flow

    got, how = refine_flow(p1, p2, full[v])
    flow = np.full_like(full, np.nan)
    flow[v] = got
    return {"flow": flow, "flow_network": full, "refine_static": np.asarray(how.static),
            "refine_groups": np.asarray(how.groups)}


def predict(checkpoint: str | os.PathLike, inputs: list[str], output: str | os.PathLike, *, num_points: int | None = None,
            device: str = "auto", seed: int = 0, backward_flow: list[str] | None = None,
            flow_checkpoint: str | os.PathLike | None = None, layout: str | None = None,
            icp_backward_flow: bool = False, tiling: str = "auto", ignore_extent: bool = False,
            names: dict[str, str] | None = None, sequence: bool = False, refine: bool = False) -> dict[str, Any]:
    """Run ``checkpoint`` on the frames in ``inputs`` and write its predictions to ``output``.

    ``refine`` (two-frame scene-flow networks): the flow refined by rigid motions measured on the
    two frames (:func:`meteornet.engine.refine.refine_flow`) is ``flow``, the network's own
    ``flow_network``, and ``refine_static`` / ``refine_groups`` say what it did.

    A model with ``in_channels = C > 0`` reads C feature channels per point from the frames
    (the columns after xyz, or an ``.npz``'s ``features`` / ``rgb``). A chained-flow model
    needs the backward scene flow of the frames after the oldest (each point's motion to the
    previous frame; for a scene-flow model not of the last frame, whose backward flow is the
    inverse of what it predicts): either ``backward_flow`` files, one ``(N_t, 3)`` ``.npy`` /
    ``.npz`` (key ``backward_flow``) per such frame, oldest first, or ``flow_checkpoint``, a
    two-frame scene-flow model that estimates them (written to the output as
    ``backward_flow_<t>``), as the paper does for Synthia, or ``icp_backward_flow``: each
    frame's rigid motion onto the frame before, found by ICP on its valid points (also
    written); a checkpoint trained on ICP's flows (``data.backward_flow: icp``) estimates
    them so when given none. ``layout``: the columns of raw ``.bin`` inputs (:mod:`meteornet.data.formats.bin_layouts`).

    The frames are compared with what the network was trained on (:mod:`meteornet.engine.extent`):
    frames spanning far more than the training frames run in tiles of the trained extent
    (``tiling`` ``auto``, the default; ``on``: always; ``off``: never, and such frames are refused),
    frames far smaller run whole with a note; ``ignore_extent`` runs them whole all the same. The output
    says how (``extent_note``, ``tiles``). ``names``: the option names the messages give."""
    from pathlib import Path

    from ..data.formats.point_files import read_vectors, write_ply
    from ..data.registry import class_names

    ply = Path(output).suffix.lower() == ".ply"
    main = _Loaded(checkpoint, device, num_points)
    if ply and main.task.name == "cls":
        raise ValueError(f"--output {output}: a .ply holds points; {checkpoint} classifies whole sequences (one label): "
                         "write an .npz")
    T = main.num_frames
    if refine:
        from .refine import check_refinable

        check_refinable(main.task.name, T, str(checkpoint))
    flow_model = None
    ways = [w for w, v in (("--backward-flow", backward_flow), ("--flow-checkpoint", flow_checkpoint),
                           ("--icp-backward-flow", icp_backward_flow)) if v]
    if not main.chained and ways:
        raise ValueError(f"{checkpoint} uses direct grouping: it takes no backward flow ({', '.join(ways)})")
    if main.chained:
        if len(ways) > 1:
            raise ValueError(f"give the backward flow one way, not both: {' and '.join(ways)}")
        icp_backward_flow = icp_backward_flow or (not ways and main.rc.data.backward_flow == "icp")
        if not backward_flow and not flow_checkpoint and not icp_backward_flow:
            raise ValueError(f"{checkpoint} uses chained-flow grouping: it needs the backward scene flow of the frames "
                             "after the oldest, as --backward-flow FILE ... (one (N, 3) .npy / .npz per frame), "
                             "--flow-checkpoint CKPT (a two-frame scene-flow model estimates it) or --icp-backward-flow "
                             "(ICP estimates each frame's rigid motion)")
        if flow_checkpoint:
            flow_model = _load_flow_model(flow_checkpoint, device)
    channels = max(main.channels, flow_model.channels if flow_model else 0)
    frames = read_frames(inputs, channels, layout, sequence)
    if len(frames) != T:
        say = {"stream": "meteornet.stream.predict.predict_stream", "sequence": "sequence=True", **(names or {})}
        organised = (f"; {inputs[0]} is read as one organised frame (H, W, C): a whole sequence (T, N, C) needs "
                     f"{say['sequence']}" if len(inputs) == 1 and not sequence and _is_3d(inputs[0]) else "")
        raise ValueError(f"{checkpoint} was trained on {T} frame(s); got {len(frames)} frame(s) from {len(inputs)} file(s): "
                         f"give {T} (oldest first), or run a longer recording window by window with {say['stream']}"
                         + organised)
    rng = np.random.Generator(np.random.PCG64(seed))
    result: dict[str, np.ndarray] = {}
    bflow = None
    if main.chained:
        need = list(range(1, T - 1 if main.task.name == "flow" else T))  # frames whose backward flow the model uses
        bflow = [np.zeros((len(f), 3), np.float32) for f in frames]
        if backward_flow:
            if len(backward_flow) != len(need):
                raise ValueError(f"{checkpoint} ({main.task.name}, {T} frames) needs the backward flow of {len(need)} "
                                 f"frame(s) (frames {', '.join(str(t + 1) for t in need)} of {T}, oldest = 1); "
                                 f"got {len(backward_flow)} file(s)")
            for t, path in zip(need, backward_flow):
                b = read_vectors(path)
                if len(b) != len(frames[t]):
                    raise ValueError(f"{path}: backward flow of {len(b)} points for frame {t + 1}, which has "
                                     f"{len(frames[t])} points")
                bflow[t] = b
        elif icp_backward_flow:  # each frame's rigid motion onto the one before
            for t in need:
                bflow[t] = _rigid_backward_flow(frames[t], frames[t - 1])
                result[f"backward_flow_{t}"] = bflow[t]
        else:
            frng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 1])))
            for t in need:
                bflow[t] = _two_frame_flow(flow_model, frames[t][:, :flow_model.channels + 3],
                                           frames[t - 1][:, :flow_model.channels + 3], frng)
                result[f"backward_flow_{t}"] = bflow[t]
    # invalid points (NaN, inf, at the origin) stay out of the network's input; their outputs are
    # -1 (labels) or NaN (flow), so every output row still matches its input row
    valid = [valid_rows(f[:, :3 + channels]) for f in frames]
    dropped = int(sum((~v).sum() for v in valid))
    result["invalid_points"] = np.asarray(dropped)
    frames_main = [f[v, :3 + main.channels] for f, v in zip(frames, valid)]
    if bflow is not None:
        bflow = [b[v] for b, v in zip(bflow, valid)]
    from .extent import PYTHON_NAMES, plan, run_tiles

    motion = None
    if main.ego_removed:  # the network sees every frame in the reference frame's coordinates
        from .ego import flow_frames

        frames_main, motion = flow_frames(frames_main, main.reference)  # motion: reference -> the next frame
        result["ego_motion"] = motion
    if main.aligns:  # trained on windows in the newest frame's coordinates: ICP aligns a recording's
        from .ego import into_newest

        frames_main, motions = into_newest(frames_main)
        for t, m in enumerate(motions[:-1]):
            result[f"ego_motion_{t}"] = m  # frame t's coordinates -> the newest's
    how = plan(frames_main, main.trained, main.task.name, tiling=tiling, ignore_extent=ignore_extent,
               what=str(checkpoint), names=names or PYTHON_NAMES)
    if how.note:
        result["extent_note"] = np.array(how.note)
    if how.side is not None:
        tiled = run_tiles(main, frames_main, how.side, rng, reference=main.reference, backward_flow=bflow)
        result.update(tiles=np.asarray(tiled["tiles"]), tiles_skipped=np.asarray(tiled["tiles_skipped"]),
                      tile_side_m=np.asarray(how.side))
        out = pts = None
    else:
        out, pts = main.run(frames_main, rng, bflow)
    if main.task.name == "cls":
        prob = out.softmax(-1)[0]
        result.update(probabilities=prob.cpu().numpy(), label=np.asarray(int(prob.argmax())))
    elif main.task.name == "seg":
        prob = None if out is None else out.softmax(-1)[0]  # (T, n, K)
        for t, (f, v) in enumerate(zip(frames, valid)):
            labels = np.full(len(f), -1, dtype=np.int64)
            labels[v] = (tiled["labels"][t] if out is None else
                         prob[t].argmax(-1)[nearest_index(frames_main[t][:, :3], pts[:, t])].cpu().numpy())
            result[f"labels_{t}"] = labels
            result[f"points_{t}"] = np.ascontiguousarray(f[:, :3])
        result["labels"] = result[f"labels_{T - 1}"]
    else:
        ref = main.reference
        v = valid[ref]
        full = np.full((len(frames[ref]), 3), np.nan, dtype=np.float32)
        full[v] = tiled["flow"] if out is None else flow_at(frames[ref][v], pts[:, ref], out)
        if motion is not None:
            from .ego import carried_back

            full[v] = carried_back(frames[ref][v], full[v], motion)
        result.update(flow=full, points=np.ascontiguousarray(frames[ref][:, :3]))
        if refine:
            result.update(_refined(frames[ref][v, :3], frames[1 - ref][valid[1 - ref], :3], full, v))
    names = class_names(main.rc.data.name) if main.task.name != "flow" else None
    if names is not None:
        result["class_names"] = np.array(names)  # a unicode array: loads without pickle
    if ply:  # the newest frame (seg) or the reference frame (flow), for any point-cloud viewer
        comments = tuple(f"class {k} {n}" for k, n in enumerate(names or ()))
        if main.task.name == "seg":
            write_ply(output, result[f"points_{T - 1}"], comments=("label: the predicted class of each point", *comments), label=result["labels"])
        else:
            write_ply(output, result["points"], comments=("flow: the predicted scene flow of each point",),
                      flow=result["flow"])
    else:
        atomic_savez(output, **result)
    return result
