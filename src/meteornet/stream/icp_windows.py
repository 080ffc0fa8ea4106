"""The windows of a recording for networks trained without the ego motion (``meteornet predict
--stream``): ICP measures it between the frames, as no recording has poses
(:mod:`meteornet.engine.ego`). Each window runs whole (or in tiles); the stream's per-frame cache
does not apply, as a frame's coordinates change from window to window."""

from __future__ import annotations

from collections import deque

import numpy as np

from ..engine.predict import _Loaded

#: how each kind runs its windows (the summary's "reused per frame" line)
ICP_RULE = {"flow": "every window's frames moved into the reference frame's coordinates by ICP",
            "seg": "every window's frames moved into the newest frame's coordinates by ICP"}


def _held(fr, feats, held: deque, steps: deque) -> None:
    """The frame added to the window, and ICP's motion onto it from the frame before (one ICP per
    new frame: a window's motions are the steps its frames share with the windows before)."""
    from ..engine.ego import measure_ego

    pf = (fr.points if feats is None else np.concatenate([fr.points, feats], 1)).astype(np.float32)
    if held:
        steps.append(measure_ego(held[-1][0], pf))
    held.append((pf, None))


def ego_window(main: _Loaded, fr, feats, held: deque, steps: deque, recent: deque, side: float | None,
               rng: np.random.Generator) -> dict[str, np.ndarray] | None:
    """A scene-flow network trained with the ego motion removed (``data.flow_ego: remove``): the
    window's frames moved into the reference frame's coordinates by the motions ICP measures between
    them, the network run whole or in tiles of ``side`` m, its flow carried back (None until full)."""
    from ..engine.carry import flow_at
    from ..engine.ego import carried_back, flow_frames
    from ..engine.extent import run_tiles

    _held(fr, feats, held, steps)
    if len(held) < main.num_frames:
        return None
    ref = main.reference
    frames, motion = flow_frames([a for a, _ in held], ref, list(steps))
    idx, pts = recent[ref]
    out = {"points": np.ascontiguousarray(pts), "reference": np.asarray(idx), "ego_motion": motion}
    if side is not None:
        got = run_tiles(main, frames, side, rng, reference=ref)
        flow = got["flow"]
        out["tiles"] = np.asarray([got["tiles"], got["tiles_skipped"]])
    else:
        logits, seen = main.run(frames, rng)
        flow = flow_at(frames[ref], seen[:, ref], logits)
    out["flow"] = carried_back(pts, flow, motion)
    return out


def aligned_window(main: _Loaded, fr, feats, held: deque, steps: deque, side: float | None,
                   rng: np.random.Generator) -> dict[str, np.ndarray] | None:
    """A segmentation network trained on windows in the newest frame's coordinates: each frame
    moved there by ICP's motions (one ICP per new frame, onto the one before it, composed), the
    window run whole or in tiles of ``side`` m; the newest frame's labels (None until full)."""
    from ..engine.carry import nearest_index
    from ..engine.ego import into_newest
    from ..engine.extent import run_tiles

    _held(fr, feats, held, steps)
    if len(held) < main.num_frames:
        return None
    frames, motions = into_newest([a for a, _ in held], list(steps))
    out = {"points": np.ascontiguousarray(fr.points), "ego_motions": np.stack(motions[:-1])}
    if side is not None:
        got = run_tiles(main, frames, side, rng, reference=main.reference)
        out.update(labels=got["labels"][-1], tiles=np.asarray([got["tiles"], got["tiles_skipped"]]))
    else:
        logits, pts = main.run(frames, rng)
        out["labels"] = logits[0, -1].argmax(-1)[nearest_index(frames[-1], pts[:, -1])].cpu().numpy()
    return out
