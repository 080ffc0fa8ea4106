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

Occlusion: a reference point is *valid* (``mask``) when its next-frame pixel lies in the
image and the next frame's disparity there (nearest pixel) agrees with the predicted one
within ``occlusion_tol`` px; otherwise it is hidden (or leaves the view) in the next frame
and is excluded from the loss and the metrics, as FlowNet3D's ``valid_mask1``.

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
                   depth_cut: float = DEPTH_CUT, occlusion_tol: float = 1.0) -> None:
    """The 4-frame sample with reference frame ``t`` of one video -> ``out`` (atomic)."""
    from ..utils.atomic import atomic_savez
    from .msr_action import resample_indices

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
            mask = visible_next(disp[t], dc, of, disp[t + 1], idx, occlusion_tol) & np.isfinite(flow).all(1)
            arrays["flow"] = np.where(np.isfinite(flow), flow, 0.0).astype(np.float32)
            arrays["mask"] = mask
        if f in (t - 1, t) and vid.has("dchange_past", f) and vid.has("flow_past", f):
            bf = scene_flow(disp[f], vid.read("dchange_past", f), vid.read("flow_past", f), idx, pts)
            arrays[f"backward_flow{k}"] = np.where(np.isfinite(bf), bf, 0.0).astype(np.float32)
    if ("backward_flow1" in arrays) != ("backward_flow3" in arrays):
        arrays.pop("backward_flow1", None)
        arrays.pop("backward_flow3", None)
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
