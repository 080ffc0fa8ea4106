"""Pictures of sequences and predictions: a Rerun recording (``.rrd``) for the Rerun viewer,
and headless PNG / GIF (matplotlib) for reports.

A sequence is a list of frames, each a dict with ``points (N, 3)`` and optionally
``labels (N,)`` (predicted classes), ``truth (N,)`` (true classes), ``flow (N, 3)``
(predicted scene flow), ``true_flow (N, 3)`` and ``timestamp``.

* :func:`write_rerun`: one entity per cloud (``world/prediction``, ``world/truth``,
  ``world/points``), scene flow as ``world/flow`` arrows, a ``frame`` timeline (and a
  ``time`` timeline from the timestamps), the class names and colours as an annotation context
  (the viewer's legend).
* :func:`write_picture`: PNG of one frame or GIF of all, bird's-eye (``view="bev"``) or
  perspective, predicted labels beside the truth when both are given; flow as arrows.
* :func:`sequence_from_run`: a sequence of a trained run's dataset with the network's
  predictions (what ``meteornet show`` draws).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: class colours (RGB 0-255), tab10 then tab20's light shades
PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
                    [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207], [174, 199, 232], [255, 187, 120],
                    [152, 223, 138], [255, 152, 150], [197, 176, 213], [196, 156, 148], [247, 182, 210],
                    [199, 199, 199], [219, 219, 141], [158, 218, 229]], dtype=np.uint8)
NEUTRAL = np.array([90, 90, 90], dtype=np.uint8)


def class_colours(labels: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colour of every label (negative: grey)."""
    lab = np.asarray(labels).astype(np.int64)
    out = PALETTE[np.mod(np.maximum(lab, 0), len(PALETTE))]
    out[lab < 0] = NEUTRAL
    return out


def _check(frames: list[dict]) -> None:
    if not frames:
        raise ValueError("no frames to show")
    for i, f in enumerate(frames):
        p = np.asarray(f.get("points"))
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"frame {i}: points must have shape (N, 3), got {p.shape}")
        for k in ("labels", "truth"):
            if f.get(k) is not None and len(f[k]) != len(p):
                raise ValueError(f"frame {i}: {k} has {len(f[k])} entries for {len(p)} points")
        for k in ("flow", "true_flow"):
            if f.get(k) is not None and np.asarray(f[k]).shape != p.shape:
                raise ValueError(f"frame {i}: {k} must have shape {p.shape}, got {np.asarray(f[k]).shape}")


def write_rerun(frames: list[dict], path: str | os.PathLike, *, classes: list[str] | None = None,
                application_id: str = "meteornet") -> Path:
    """A Rerun recording of ``frames`` at ``path`` (``.rrd``); open it with ``rerun path``."""
    import rerun as rr

    _check(frames)
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    rec = rr.RecordingStream(application_id)
    rec.save(str(tmp))
    if classes is not None:
        rec.log("/", rr.AnnotationContext([(i, name, tuple(int(c) for c in PALETTE[i % len(PALETTE)]))
                                           for i, name in enumerate(classes)]), static=True)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for i, f in enumerate(frames):
        rec.set_time("frame", sequence=i)
        if f.get("timestamp") is not None:
            rec.set_time("time", duration=float(f["timestamp"]))
        p = np.asarray(f["points"], dtype=np.float32)
        if f.get("labels") is None and f.get("truth") is None:
            rec.log("world/points", rr.Points3D(p, radii=0.05))
        if f.get("labels") is not None:
            rec.log("world/prediction", rr.Points3D(p, class_ids=np.asarray(f["labels"]).astype(np.uint16), radii=0.05))
        if f.get("truth") is not None:
            rec.log("world/truth", rr.Points3D(p, class_ids=np.asarray(f["truth"]).astype(np.uint16), radii=0.05))
        if f.get("flow") is not None:
            rec.log("world/flow", rr.Arrows3D(origins=p, vectors=np.asarray(f["flow"], dtype=np.float32)))
        if f.get("true_flow") is not None:
            rec.log("world/true_flow", rr.Arrows3D(origins=p, vectors=np.asarray(f["true_flow"], dtype=np.float32),
                                                   colors=(120, 120, 120)))
    rec.flush()
    del rec
    os.replace(tmp, path)
    return path


def _panels(f: dict) -> list[tuple[str, np.ndarray | None, str]]:
    if f.get("labels") is not None and f.get("truth") is not None:
        return [("prediction", f["labels"], "labels"), ("truth", f["truth"], "labels")]
    if f.get("flow") is not None and f.get("true_flow") is not None:
        err = np.asarray(f["flow"], dtype=np.float64) - np.asarray(f["true_flow"], dtype=np.float64)
        return [("true flow", f["true_flow"], "flow"), ("predicted flow", f["flow"], "flow"), ("error", err, "flow")]
    for k, kind in (("labels", "labels"), ("truth", "labels"), ("flow", "flow"), ("true_flow", "flow")):
        if f.get(k) is not None:
            return [(k.replace("_", " "), f[k], kind)]
    return [("points", None, "points")]


#: arrows drawn per flow panel (every k-th point), and the length of the 95th-percentile arrow as a
#: share of the view's width: a 0.1 m flow over a 100 m street must show
ARROWS, ARROW_SHARE = 600, 0.04


def _flow_scale(panels, limits) -> tuple[float, float]:
    """One arrow scale and colour range for every flow panel of a frame: (metres of flow per metre
    drawn, the magnitude at the top of the colour map)."""
    mags = np.concatenate([np.linalg.norm(np.nan_to_num(np.asarray(v, dtype=np.float64)[:, :2]), axis=1)
                           for _, v, k in panels if k == "flow"])
    top = float(np.percentile(mags, 95)) if mags.size else 0.0
    top = top if top > 0 else 1.0
    width = max(limits[0][1] - limits[0][0], limits[1][1] - limits[1][0])
    return top / (ARROW_SHARE * width), top


def _colour_bar(fig, ax, mappable, *, fraction: float, pad: float) -> None:
    """The flow panels' one colour bar, beside the last panel."""
    bar = fig.colorbar(mappable, ax=ax, fraction=fraction, pad=pad)
    bar.set_label("|flow| (m per frame)", fontsize=7)
    bar.ax.tick_params(labelsize=6)


def _draw(fig, f: dict, view: str, limits, classes, title: str | None) -> None:
    panels = _panels(f)
    p = np.asarray(f["points"])
    scale, top = _flow_scale(panels, limits) if any(k == "flow" for _, _, k in panels) else (1.0, 1.0)
    for j, (name, value, kind) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), j + 1, projection="3d" if view == "perspective" else None)
        col = class_colours(value) / 255.0 if kind == "labels" else np.tile(NEUTRAL / 255.0, (len(p), 1))
        step = max(1, len(p) // ARROWS)
        v = np.nan_to_num(np.asarray(value, dtype=np.float64)) if kind == "flow" else None
        mag = np.linalg.norm(v[::step], axis=1) if kind == "flow" else None
        last = j == len(panels) - 1
        if view == "perspective":
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=col, s=1.5, depthshade=False, linewidths=0)
            ax.set_xlim(limits[0]), ax.set_ylim(limits[1]), ax.set_zlim(limits[2])
            ax.set_zlabel("z (m)", fontsize=7)
            ax.view_init(elev=28, azim=-60)
            if kind == "flow":
                q, w = p[::step], v[::step] / scale
                import matplotlib

                colours = matplotlib.colormaps["viridis"](np.clip(mag / top, 0, 1))
                ax.quiver(q[:, 0], q[:, 1], q[:, 2], w[:, 0], w[:, 1], w[:, 2], colors=colours, linewidths=0.6,
                          arrow_length_ratio=0.3)
                if last:
                    _colour_bar(fig, ax, matplotlib.cm.ScalarMappable(matplotlib.colors.Normalize(0, top), "viridis"),
                                fraction=0.03, pad=0.08)
        else:
            ax.scatter(p[:, 0], p[:, 1], c=col, s=1.5, linewidths=0)
            ax.set_xlim(limits[0]), ax.set_ylim(limits[1])
            ax.set_aspect("equal")
            if kind == "flow":
                arrows = ax.quiver(p[::step, 0], p[::step, 1], v[::step, 0], v[::step, 1], mag, angles="xy",
                                   scale_units="xy", scale=scale, width=0.004, cmap="viridis", clim=(0, top))
                if last:
                    _colour_bar(fig, ax, arrows, fraction=0.046, pad=0.02)
        ax.set_xlabel("x (m)", fontsize=7), ax.set_ylabel("y (m)", fontsize=7)
        unit = " (m per frame)" if kind == "flow" else " (class)" if kind == "labels" else ""
        ax.set_title(name + unit, fontsize=9)
        ax.tick_params(labelsize=6)
    if classes is not None and any(k == "labels" for _, _, k in panels):
        import matplotlib.patches as mpatches

        present = sorted({int(c) for _, v, k in panels if k == "labels" for c in np.unique(v) if c >= 0})
        handles = [mpatches.Patch(color=PALETTE[c % len(PALETTE)] / 255.0, label=classes[c] if c < len(classes) else str(c))
                   for c in present]
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=7, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)


def view_limits(points: np.ndarray, extent: float | None = None) -> list[tuple[float, float]]:
    """The drawn box: ``extent`` metres around the sensor in x and y, else the 0.5th to 99.5th
    percentile of the points on each axis (a stray return 150 m away does not shrink the scene to
    a corner), padded by 3 %."""
    lo, hi = np.percentile(np.asarray(points, dtype=np.float64), [0.5, 99.5], axis=0)
    if extent is not None:
        lo[:2], hi[:2] = -extent, extent
    pad = 0.03 * float((hi - lo).max())
    return [(float(lo[k] - pad), float(hi[k] + pad)) for k in range(3)]


def write_picture(frames: list[dict], path: str | os.PathLike, *, view: str = "bev", classes: list[str] | None = None,
                  size: tuple[int, int] = (960, 480), fps: float = 3.0, title: str | None = None,
                  extent: float | None = None) -> Path:
    """``.png``: the last frame; ``.gif``: every frame. ``size`` in pixels; ``extent``: the metres
    around the sensor drawn in x and y (default: :func:`view_limits` of the points)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    if view not in ("bev", "perspective"):
        raise ValueError(f"view must be 'bev' or 'perspective', got {view!r}")
    _check(frames)
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".png", ".gif"):
        raise ValueError(f"{path}: a picture is a .png (one frame) or a .gif (every frame), got {suffix or 'no suffix'}")
    if extent is not None and not extent > 0:
        raise ValueError(f"extent must be > 0 metres, got {extent}")
    limits = view_limits(np.concatenate([np.asarray(f["points"]) for f in frames]), extent)
    images = []
    for i, f in enumerate(frames if suffix == ".gif" else frames[-1:]):
        fig = plt.figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
        _draw(fig, f, view, limits, classes, None if title is None else title.format(frame=i))
        fig.canvas.draw()
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()))
        plt.close(fig)
    tmp = path.with_name(path.name + ".part")
    if suffix == ".png":
        images[0].save(tmp, format="PNG")
    else:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    os.replace(tmp, path)
    return path


def sequence_from_run(checkpoint: str | os.PathLike, *, split: str = "test", index: int = 0, count: int = 1,
                      device: str = "cpu") -> tuple[list[dict], list[str] | None]:
    """Frames of ``count`` consecutive samples of a run's dataset split with the network's
    predictions: segmentation, the newest frame of each sample (labels and truth); scene
    flow, the reference frame (predicted and true flow). Returns the frames and the class
    names."""
    import torch

    from .data.registry import class_names
    from .engine.build import to_device
    from .engine.run import load_run

    run = load_run(checkpoint, device)
    ds = run.dataset(split)
    if not 0 <= index < len(ds) or index + count > len(ds):
        raise ValueError(f"--index {index} --count {count}: the {split} split has {len(ds)} samples")
    frames = []
    for k in range(index, index + count):
        item = ds[k]
        batch = to_device(torch.utils.data.default_collate([item]), run.device)
        with torch.no_grad():
            out = run.task.forward(run.model, batch)
        pts = batch["points"][0]
        if run.task.name == "seg":
            frames.append({"points": pts[-1].cpu().numpy(), "labels": out[0, -1].argmax(-1).cpu().numpy(),
                           "truth": batch["labels"][0, -1].cpu().numpy()})
        elif run.task.name == "flow":
            T = pts.shape[0]
            ref = run.model.reference_index(T) if hasattr(run.model, "reference_index") else T - 2
            frames.append({"points": pts[ref].cpu().numpy(), "flow": out[0].cpu().numpy(),
                           "true_flow": batch["flow"][0].cpu().numpy()})
        else:
            raise ValueError(f"{checkpoint}: show draws segmentation and scene-flow runs; this one is {run.task.name}")
    names = class_names(run.rc.data.name) if run.task.name == "seg" else None
    return frames, None if names is None else list(names)


def write_clouds(clouds: list[tuple[str, np.ndarray]], path: str | os.PathLike, *, extent: float | None = None,
                 panel: tuple[int, int] = (560, 560)) -> Path:
    """A ``.png`` of point clouds side by side from above (x right, y up), each ``(title,
    points (N, 3))`` coloured by height (its own 2nd-98th percentile), within ``extent`` metres
    of the origin in x and y (default: all points)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not clouds:
        raise ValueError("no clouds to draw")
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: write_clouds writes a .png")
    _check([{"points": np.asarray(p)} for _, p in clouds])
    fig = plt.figure(figsize=(panel[0] * len(clouds) / 100, panel[1] / 100), dpi=100)
    for j, (title, p) in enumerate(clouds):
        p = np.asarray(p, dtype=np.float64)
        if extent is not None:
            p = p[(np.abs(p[:, 0]) <= extent) & (np.abs(p[:, 1]) <= extent)]
        ax = fig.add_subplot(1, len(clouds), j + 1)
        lo, hi = np.percentile(p[:, 2], [2, 98]) if len(p) else (0.0, 1.0)
        order = np.argsort(p[:, 2])  # higher points drawn last
        ax.scatter(p[order, 0], p[order, 1], c=np.clip(p[order, 2], lo, hi), cmap="viridis", s=0.3, linewidths=0)
        if extent is not None:
            ax.set_xlim(-extent, extent), ax.set_ylim(-extent, extent)
        ax.set_aspect("equal")
        ax.set_title(f"{title}: {len(p):,} points", fontsize=9)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    fig.savefig(tmp, format="png")
    plt.close(fig)
    os.replace(tmp, path)
    return path
