"""FlyingThings3D multi-frame scene flow from the raw release (the authors never released
their preprocessing): PFM disparity / disparity change / optical flow -> 4-frame samples.

Raw layout (the "Scene Flow Datasets" release of Freiburg, left camera)::

    disparity/<SPLIT>/<A|B|C>/<NNNN>/left/<FFFF>.pfm
    disparity_change/<SPLIT>/<A|B|C>/<NNNN>/into_future/left/<FFFF>.pfm
    disparity_change/<SPLIT>/<A|B|C>/<NNNN>/into_past/left/<FFFF>.pfm          (optional)
    optical_flow/<SPLIT>/<A|B|C>/<NNNN>/into_future/left/OpticalFlowIntoFuture_<FFFF>_L.pfm
    optical_flow/<SPLIT>/<A|B|C>/<NNNN>/into_past/left/OpticalFlowIntoPast_<FFFF>_L.pfm  (optional)

with ``SPLIT`` = TRAIN / TEST and 10 frames (0006..0015) per video.

Geometry (FlowNet3D's two-frame recipe): focal length 1050 px, principal point (480, 270),
baseline 1, so a pixel (u, v) with disparity d is ``z = 1050 / d``,
``x = (u - 480) z / 1050``, ``y = (v - 270) z / 1050`` (camera frame: x right, y down, z
forward). Its position in the next frame is the back-projection of ``(u + flow_u,
v + flow_v)`` at disparity ``d + disparity_change``; the scene flow is the difference.
Points with depth >= ``depth_cut`` (35) are dropped, in every frame.

Axes (``axes``): FlowNet3D's recipe back-projects the PFM rows as stored, bottom row first,
so its y axis points *up* and is offset by one pixel row: ``y_FlowNet3D = (H - 1 - v - 270) z
/ 1050 = -y - z / 1050``. ``axes="flownet3d"`` (default) writes that frame, so samples of
this preparation and FlowNet3D's released ``.npz`` files share one coordinate frame (a model
trained on one is not fed the other mirrored); ``axes="image"`` keeps the y-down frame above.

Occlusion (``mask_rule``): a reference point is *valid* (``mask``) when it is still seen in
the next frame; invalid points are excluded from the loss and the metrics, as FlowNet3D's
``valid_mask1``. ``"disparity"`` (default): its next-frame pixel (rounded) lies in the
image and the next frame's disparity there agrees with the predicted one within
``occlusion_tol`` px, a two-sided test. ``"flownet3d"``: FlowNet3D's rule, the landing
pixel strictly inside the image (``0 < x < W``, ``0 < y < H`` in its bottom-first rows) and
the next frame's depth there (bilinear) minus the predicted depth > -0.5, a one-sided test
(a point may land in front of the visible surface, not more than 0.5 behind it).

A sample is the reference frame t with t-2, t-1 before it and t+1 after it, written as
MeteorNet's multi-frame ``.npz`` (``points4, points3, points1, points2`` = frames t-2, t-1,
t, t+1; ``flow`` and ``mask`` of ``points1``), each frame an independent random subset of
``num_points`` pixels (so there are no exact correspondences between frames). With the
``into_past`` files present it also stores ``backward_flow1`` / ``backward_flow3`` (frames t
and t-1 to their predecessors), the ground-truth flow chained-flow grouping needs.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
from ...utils.paths import need_dir
from .jobs import Summary, run_jobs
from .flow_checks import check_flow_file

FOCAL = 1050.0
CX, CY = 480.0, 270.0
DEPTH_CUT = 35.0


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """``(H, W)`` or ``(H, W, 3)`` float32 image of a PFM file (header lines ``PF``/``Pf``,
    ``W H``, scale; negative scale = little-endian; rows stored bottom first), top row first."""
    p = Path(path)
    data = p.read_bytes()
    lines, pos = [], 0
    while len(lines) < 3:
        end = data.find(b"\n", pos)
        if end < 0:
            raise ValueError(f"{p}: truncated PFM header")
        lines.append(data[pos:end].decode("ascii", "replace").strip())
        pos = end + 1
    if lines[0] not in ("PF", "Pf"):
        raise ValueError(f"{p}: not a PFM file (header {lines[0][:10]!r})")
    try:
        width, height = (int(v) for v in lines[1].split())
        scale = float(lines[2])
    except ValueError:
        raise ValueError(f"{p}: bad PFM header {' / '.join(lines)[:60]!r}") from None
    channels = 3 if lines[0] == "PF" else 1
    count = width * height * channels
    if len(data) - pos < 4 * count:
        raise ValueError(f"{p}: PFM data is {len(data) - pos} bytes, {width} x {height} x {channels} needs {4 * count}")
    img = np.frombuffer(data, dtype="<f4" if scale < 0 else ">f4", count=count, offset=pos).astype(np.float32)
    img = img.reshape(height, width, channels) if channels == 3 else img.reshape(height, width)
    return np.ascontiguousarray(img[::-1])


def write_pfm(path: str | os.PathLike, img: np.ndarray) -> None:
    """Write ``(H, W)`` or ``(H, W, 3)`` float32 as a little-endian PFM (top row first in ``img``)."""
    img = np.asarray(img, dtype="<f4")
    kind = "PF" if img.ndim == 3 else "Pf"
    h, w = img.shape[:2]
    Path(path).write_bytes(f"{kind}\n{w} {h}\n-1.0\n".encode() + np.ascontiguousarray(img[::-1]).tobytes())


def backproject(u: np.ndarray, v: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    """``(N, 3)`` camera coordinates of pixels ``(u, v)`` with disparity ``> 0``."""
    z = FOCAL / disparity
    return np.stack([(u - CX) * z / FOCAL, (v - CY) * z / FOCAL, z], -1)


def frame_points(disparity: np.ndarray, depth_cut: float = DEPTH_CUT) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (flat indices) with positive disparity and depth < ``depth_cut``, and their points."""
    H, W = disparity.shape
    d = disparity.reshape(-1)
    with np.errstate(divide="ignore"):
        ok = (d > 0) & (FOCAL / np.where(d > 0, d, 1.0) < depth_cut)
    idx = np.nonzero(ok)[0]
    return idx, backproject((idx % W).astype(np.float64), (idx // W).astype(np.float64), d[idx].astype(np.float64))


def scene_flow(disparity: np.ndarray, disparity_change: np.ndarray, optical_flow: np.ndarray, idx: np.ndarray,
               points: np.ndarray) -> np.ndarray:
    """3D flow of the pixels ``idx`` (flat) of a frame whose points are ``points``."""
    H, W = disparity.shape
    u, v = (idx % W).astype(np.float64), (idx // W).astype(np.float64)
    of = optical_flow.reshape(-1, optical_flow.shape[-1])[idx].astype(np.float64)
    d2 = disparity.reshape(-1)[idx].astype(np.float64) + disparity_change.reshape(-1)[idx].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        p2 = backproject(u + of[:, 0], v + of[:, 1], d2)
    return p2 - points


def to_flownet3d(height: int) -> np.ndarray:
    """The linear map of our (x, y, z) to FlowNet3D's axes for images of ``height`` rows: it
    back-projects row ``height - 1 - v`` with the fixed centre 270, so ``y' = -y + (height - 1
    - 2 * 270) z / 1050`` (``-y - z / 1050`` for the release's 540 rows); flows map alike."""
    return np.array([[1.0, 0.0, 0.0], [0.0, -1.0, (height - 1 - 2 * CY) / FOCAL], [0.0, 0.0, 1.0]])


def _bilinear_flownet3d(vmap: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """FlowNet3D's ``bilinear_interp_val`` at (y, x), vectorised, with its clamping at the
    last row / column (where its weights no longer sum to one) kept as it is."""
    h, w = vmap.shape
    x1, y1 = x.astype(np.int64), y.astype(np.int64)
    x2, y2 = np.minimum(x1 + 1, w - 1), np.minimum(y1 + 1, h - 1)
    return (vmap[y1, x1] * (x2 - x) * (y2 - y) + vmap[y1, x2] * (x - x1) * (y2 - y)
            + vmap[y2, x1] * (x2 - x) * (y - y1) + vmap[y2, x2] * (x - x1) * (y - y1))


def visible_next_flownet3d(disparity: np.ndarray, disparity_change: np.ndarray, optical_flow: np.ndarray,
                           next_disparity: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """FlowNet3D's visibility mask of the pixels ``idx`` (top-first images; its test runs in
    its bottom-first rows, see the module docstring)."""
    H, W = disparity.shape
    of = optical_flow.reshape(-1, optical_flow.shape[-1])[idx].astype(np.float64)
    x2 = (idx % W) + of[:, 0]
    y2 = (H - 1 - idx // W) - of[:, 1]  # its row index counts from the bottom; flow_v points down
    inside = (y2 > 0) & (y2 < H) & (x2 > 0) & (x2 < W)
    with np.errstate(divide="ignore", invalid="ignore"):
        future_depth = FOCAL / (disparity.reshape(-1)[idx].astype(np.float64) + disparity_change.reshape(-1)[idx])
        next_depth = FOCAL / next_disparity[::-1].astype(np.float64)
        seen = np.zeros(len(idx))
        seen[inside] = _bilinear_flownet3d(next_depth, y2[inside], x2[inside])
        return inside & (seen - future_depth > -0.5)


def visible_next(disparity: np.ndarray, disparity_change: np.ndarray, optical_flow: np.ndarray, next_disparity: np.ndarray,
                 idx: np.ndarray, tol: float) -> np.ndarray:
    """Mask of the pixels ``idx`` still seen in the next frame (see the module docstring)."""
    H, W = disparity.shape
    of = optical_flow.reshape(-1, optical_flow.shape[-1])[idx]
    u2 = np.rint(idx % W + of[:, 0]).astype(np.int64)
    v2 = np.rint(idx // W + of[:, 1]).astype(np.int64)
    inside = (u2 >= 0) & (u2 < W) & (v2 >= 0) & (v2 < H)
    d_pred = disparity.reshape(-1)[idx] + disparity_change.reshape(-1)[idx]
    d_seen = np.where(inside, next_disparity[np.clip(v2, 0, H - 1), np.clip(u2, 0, W - 1)], np.nan)
    with np.errstate(invalid="ignore"):
        return inside & (d_pred > 0) & (np.abs(d_seen - d_pred) <= tol)


def video_dirs(raw: Path, split: str) -> list[tuple[str, str]]:
    """(letter, number) of every video of ``split`` (TRAIN / TEST) with a disparity folder."""
    base = raw / "disparity" / split
    if not base.is_dir():
        return []
    return [(s.name, v.name) for s in sorted(base.iterdir()) if s.is_dir() for v in sorted(s.iterdir()) if (v / "left").is_dir()]


class _Video:
    def __init__(self, raw: Path, split: str, letter: str, number: str):
        self.raw, self.key = raw, (split, letter, number)

    def _path(self, kind: str, frame: int) -> Path:
        split, letter, number = self.key
        r = self.raw
        if kind == "disparity":
            return r / "disparity" / split / letter / number / "left" / f"{frame:04d}.pfm"
        direction = "into_future" if kind.endswith("future") else "into_past"
        if kind.startswith("dchange"):
            return r / "disparity_change" / split / letter / number / direction / "left" / f"{frame:04d}.pfm"
        name = "OpticalFlowIntoFuture" if direction == "into_future" else "OpticalFlowIntoPast"
        return r / "optical_flow" / split / letter / number / direction / "left" / f"{name}_{frame:04d}_L.pfm"

    def read(self, kind: str, frame: int) -> np.ndarray:
        p = self._path(kind, frame)
        if not p.exists():
            raise FileNotFoundError(f"{p} is missing")
        return read_pfm(p)

    def has(self, kind: str, frame: int) -> bool:
        return self._path(kind, frame).exists()


def prepare_sample(raw: Path, split: str, letter: str, number: str, t: int, out: Path, num_points: int, seed: int,
                   depth_cut: float = DEPTH_CUT, occlusion_tol: float = 1.0, axes: str = "flownet3d",
                   mask_rule: str = "disparity") -> None:
    """The 4-frame sample with reference frame ``t`` of one video -> ``out`` (atomic)."""
    if axes not in ("flownet3d", "image"):
        raise ValueError(f"axes must be 'flownet3d' (y up, FlowNet3D's files) or 'image' (y down), got {axes!r}")
    if mask_rule not in ("disparity", "flownet3d"):
        raise ValueError(f"mask_rule must be 'disparity' or 'flownet3d', got {mask_rule!r}")
    from ...utils.atomic import atomic_savez
    from ..pipeline.sampling import resample_indices

    vid = _Video(raw, split, letter, number)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, ord(split[1]), ord(letter), int(number), t])))
    arrays: dict[str, np.ndarray] = {}
    disp = {f: vid.read("disparity", f) for f in (t - 2, t - 1, t, t + 1)}
    keys = {t - 2: "4", t - 1: "3", t: "1", t + 1: "2"}
    for f, k in keys.items():
        idx, pts = frame_points(disp[f], depth_cut)
        if len(idx) == 0:
            raise ValueError(f"frame {f:04d} of {split}/{letter}/{number} has no pixel closer than depth {depth_cut}")
        sel = resample_indices(len(idx), num_points, rng)
        idx, pts = idx[sel], pts[sel]
        arrays[f"points{k}"] = pts.astype(np.float32)
        if f == t:
            dc, of = vid.read("dchange_future", t), vid.read("flow_future", t)
            flow = scene_flow(disp[t], dc, of, idx, pts)
            if mask_rule == "flownet3d":
                mask = visible_next_flownet3d(disp[t], dc, of, disp[t + 1], idx)
            else:
                mask = visible_next(disp[t], dc, of, disp[t + 1], idx, occlusion_tol)
            mask &= np.isfinite(flow).all(1)
            arrays["flow"] = np.where(np.isfinite(flow), flow, 0.0).astype(np.float32)
            arrays["mask"] = mask
        if f in (t - 1, t) and vid.has("dchange_past", f) and vid.has("flow_past", f):
            bf = scene_flow(disp[f], vid.read("dchange_past", f), vid.read("flow_past", f), idx, pts)
            arrays[f"backward_flow{k}"] = np.where(np.isfinite(bf), bf, 0.0).astype(np.float32)
    if ("backward_flow1" in arrays) != ("backward_flow3" in arrays):
        arrays.pop("backward_flow1", None)
        arrays.pop("backward_flow3", None)
    if axes == "flownet3d":  # every array here is points or flows (differences of points): one linear map
        m = to_flownet3d(disp[t].shape[0])
        for k, a in arrays.items():
            if k != "mask":
                arrays[k] = (a.astype(np.float64) @ m.T).astype(np.float32)
    atomic_savez(out, **arrays)


SAMPLE_NAME = re.compile(r"^([ABC])_(\d{4})_(\d{4})\.npz$")


def sample_list(raw: Path, split: str, count: int | None, seed: int) -> list[tuple[str, str, int]]:
    """(letter, video, reference frame) of ``count`` samples drawn without replacement from
    every (video, t) whose disparity maps t-2..t+1 exist (t = 8..14 in a full 0006..0015
    video; all of them when ``count`` is None); the draw depends on ``seed`` and the set of
    videos only, so a rerun resumes."""
    cands = []
    for letter, number in video_dirs(raw, split):
        have = {int(f.stem) for f in (raw / "disparity" / split / letter / number / "left").glob("*.pfm") if f.stem.isdigit()}
        cands += [(letter, number, t) for t in sorted(have) if {t - 2, t - 1, t + 1} <= have]
    if count is None or count >= len(cands):
        return cands
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, ord(split[1])])))
    pick = np.sort(rng.choice(len(cands), count, replace=False))
    return [cands[i] for i in pick]


# ----------------------------------------------------------------------------- prepare / check


def prepare_flyingthings3d(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                           progress: bool | None = None, train_samples: int | None = 20000, test_samples: int | None = 2000,
                           num_points: int = 8192, seed: int = 0, depth_cut: float = 35.0,
                           occlusion_tol: float = 1.0, axes: str = "flownet3d", mask_rule: str = "disparity") -> Summary:
    """Raw FlyingThings3D (``disparity/``, ``disparity_change/``, ``optical_flow/``; see
    :mod:`meteornet.data.real.flyingthings3d`) -> ``out/train/<L>_<NNNN>_<t>.npz`` and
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
            problems += check_flow_file(f)
    return problems
