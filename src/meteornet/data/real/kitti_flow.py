"""KITTI multi-frame scene flow from the raw downloads, as MeteorNet's ``gen_kitti_flow.py``.

Inputs: the KITTI scene flow 2015 release (``sceneflow/``) and the KITTI raw drives
(``raw/``)::

    sceneflow/devkit/mapping/train_mapping.txt      "<date> <drive> <frame>" per sample (or empty)
    sceneflow/training/disp_occ_0/<ID>_10.png       16-bit disparity x 256 of frame f0 (0: none)
    sceneflow/training/disp_occ_1/<ID>_10.png       16-bit disparity x 256 of f0's pixels at f0+1
    sceneflow/training/flow_occ/<ID>_10.png         16-bit optical flow: (v - 32768) / 64 (R = u, G = v)
    raw/<date>/calib_cam_to_cam.txt                 P_rect_00, P_rect_02, P_rect_03, R_rect_00
    raw/<date>/calib_velo_to_cam.txt                R, T
    raw/<date>/<drive>/velodyne_points/data/<10 digits>.bin

One sample per line of the mapping (``<ID>`` = its line number, from 0, zero-padded to 6;
an empty line is a sample without raw data and is skipped, keeping the numbering), the
recipe of the released script:

1. the disparities become depth ``z = baseline * f / d`` (``baseline`` from P_rect_02 and
   P_rect_03, ``f`` = P_rect_00[0, 0]) and every pixel ``(u, v)`` is lifted with P_rect_00:
   ``x = (u (z + P34) - P13 z - P14) / P11``, ``y = (v (z + P34) - P23 z - P24) / P22``;
   frame f0+1's pixel is ``(u + flow_u, v + flow_v)`` at disparity ``disp_occ_1``; the 3D
   flow map is the difference;
2. the raw LiDAR frames f0 .. f0+3 keep the points in front (``x > 0``) whose projection with
   ``P_rect_02 R_rect_00 Tr_velo_to_cam`` rounds inside the image;
3. each point of f0 takes the flow of one valid pixel (``disp_occ_0 > 0``) of the 4 x 4 window
   ``[int(u) - 2, int(u) + 2) x [int(v) - 2, int(v) + 2)``; the released ``find_nearest``
   walks the window by increasing distance and keeps overwriting, so it ends on the
   *farthest* valid pixel (ties: the last in row-major order, the order of numpy's sort on
   these small windows): that is the default, ``nearest=True`` takes the nearest instead
   (ties: the first in row-major order), which the function's name suggests was meant. A
   point with no valid pixel in its window has flow NaN and ``mask`` False;
4. every frame is written in rectified camera-0 coordinates (``R_rect_00 Tr_velo_to_cam``,
   float64) as ``<ID>.npz``: ``points1 .. points4`` (f0 .. f0+3), ``flow``, ``mask``.

As in the released script the flow map's validity bit (``flow_occ``'s B channel) is not
read: KITTI gives ``disp_occ_1`` and ``flow_occ`` on the pixels where ``disp_occ_0`` is
valid. The PNGs need OpenCV (``pip install 'meteornet[synthia]'``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from ...utils.paths import need_dir
from .jobs import Summary, run_jobs
from .flow_checks import check_flow_file


def read_raw_calib(path: Path) -> dict[str, np.ndarray]:
    """The numeric entries of a KITTI raw calibration file (``key: v1 v2 ...``); lines whose
    values are not numbers (``calib_time: ...``) are skipped."""
    out: dict[str, np.ndarray] = {}
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing (the KITTI raw calibration of that date)")
    for line in path.read_text().splitlines():
        key, sep, rest = line.partition(":")
        if not sep:
            continue
        try:
            out[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            continue
    return out


def date_calibration(raw: Path, date: str) -> dict[str, np.ndarray]:
    """The matrices the released script takes from its ``camera_params.py`` for one date, read
    from the raw drive's calibration files."""
    cam = read_raw_calib(raw / date / "calib_cam_to_cam.txt")
    velo = read_raw_calib(raw / date / "calib_velo_to_cam.txt")
    need = {"P_rect_00": 12, "P_rect_02": 12, "P_rect_03": 12, "R_rect_00": 9}
    for key, n in need.items():
        if key not in cam or cam[key].size != n:
            raise ValueError(f"{raw / date / 'calib_cam_to_cam.txt'}: needs {key} with {n} values")
    if velo.get("R", np.empty(0)).size != 9 or velo.get("T", np.empty(0)).size != 3:
        raise ValueError(f"{raw / date / 'calib_velo_to_cam.txt'}: needs R (9 values) and T (3 values)")
    P0, P2, P3 = (cam[k].reshape(3, 4) for k in ("P_rect_00", "P_rect_02", "P_rect_03"))
    rect = np.eye(4)
    rect[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    velo_to_cam = np.eye(4)
    velo_to_cam[:3, :3] = velo["R"].reshape(3, 3)
    velo_to_cam[:3, 3] = velo["T"]
    baseline = (P2[0, 3] - P3[0, 3] + P2[1, 3] - P3[1, 3]) / P2[0, 0]
    return {"P_rect_00": P0, "R_cam_to_rect": rect, "Tr_velo_to_cam": velo_to_cam,
            "P_velo_to_img": P2 @ rect @ velo_to_cam, "baseline": baseline, "focal": P0[0, 0]}


def _transform(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    h = np.concatenate([points, np.ones((len(points), 1))], 1) @ m.T
    return h[:, :3] / h[:, 3:4]


def _project(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    h = np.concatenate([points, np.ones((len(points), 1))], 1) @ m.T
    return h[:, :2] / h[:, 2:3]


def lift(P: np.ndarray, depth: np.ndarray, flow: np.ndarray | None = None) -> np.ndarray:
    """``(H, W, 3)`` points of every pixel of a depth map (the released ``pop_up_single_depth_map``
    with ``depth_pop_up_v2``), each pixel moved by the optical flow ``(H, W, 2)`` when given."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    if flow is not None:
        u, v = u + flow[..., 0], v + flow[..., 1]
    z = depth
    with np.errstate(invalid="ignore"):
        x = (u * (z + P[2, 3]) - P[0, 2] * z - P[0, 3]) / P[0, 0]
        y = (v * (z + P[2, 3]) - P[1, 2] * z - P[1, 3]) / P[1, 1]
    return np.stack([x, y, z], -1)


def window_flow(pixels: np.ndarray, values: np.ndarray, valid: np.ndarray, nearest: bool = False,
                search: int = 2) -> np.ndarray:
    """For each pixel ``(u, v)`` (float), the value of one valid map pixel in the window
    ``[int(u) - search, int(u) + search) x [int(v) - search, int(v) + search)``: the farthest
    (the released ``find_nearest``; ties: the last in row-major order) or, with ``nearest``,
    the nearest (ties: the first); NaN where the window holds no valid pixel."""
    H, W = valid.shape
    u0, v0 = pixels[:, 0].astype(np.int64), pixels[:, 1].astype(np.int64)  # int() truncates, as the original
    best_key = np.full(len(pixels), -1, np.int64)
    best = np.zeros((len(pixels), 2), np.int64)
    offsets = range(-search, search)
    for dy in offsets:
        for dx in offsets:
            y, x = v0 + dy, u0 + dx
            ok = (y >= 0) & (y < H) & (x >= 0) & (x < W)
            ok[ok] &= valid[y[ok], x[ok]]
            dist = dx * dx + dy * dy
            order = y * W + x  # row-major position within the window
            key = dist * H * W + order if not nearest else (8 * search * search - dist) * H * W + (H * W - 1 - order)
            take = ok & (key > best_key)
            best_key[take] = key[take]
            best[take] = np.stack([y[take], x[take]], 1)
    out = np.full((len(pixels), values.shape[-1]), np.nan)
    found = best_key >= 0
    out[found] = values[best[found, 0], best[found, 1]]
    return out


def read_disparity(path: Path) -> np.ndarray:
    from .synthia import _cv2

    img = _cv2().imread(str(path), -1)
    if img is None:
        raise ValueError(f"{path}: missing or not a readable PNG")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise ValueError(f"{path}: a KITTI disparity map is a 16-bit grayscale PNG, got {img.dtype} {img.shape}")
    return img.astype(np.float64) / 256.0


def read_optical_flow(path: Path) -> np.ndarray:
    """``(H, W, 2)`` optical flow (u, v) of a KITTI ``flow_occ`` PNG: ``(value - 32768) / 64``."""
    from .synthia import _cv2

    img = _cv2().imread(str(path), -1)
    if img is None:
        raise ValueError(f"{path}: missing or not a readable PNG")
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint16:
        raise ValueError(f"{path}: a KITTI flow map is a 16-bit 3-channel PNG, got {img.dtype} {img.shape}")
    bgr = img.astype(np.float64)
    return np.stack([(bgr[..., 2] - 32768.0) / 64.0, (bgr[..., 1] - 32768.0) / 64.0], -1)


def read_mapping(path: Path) -> list[tuple[str, str, int] | None]:
    """Every line of the scene-flow ``train_mapping.txt``: ``(date, drive, frame)``, or None
    for an empty line (a sample without raw data)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing (devkit/mapping/train_mapping.txt of the scene flow release)")
    out: list[tuple[str, str, int] | None] = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            out.append(None)
            continue
        if len(parts) != 3 or not parts[2].isdigit():
            raise ValueError(f"{path}:{n}: expected '<date> <drive> <frame>', got {line[:60]!r}")
        out.append((parts[0], parts[1], int(parts[2])))
    return out


def prepare_sample(sceneflow: Path, raw: Path, index: int, date: str, drive: str, frame: int, out: Path,
                   nearest: bool = False) -> None:
    """One ``<ID>.npz`` of the mapping's line ``index`` (see the module docstring), atomic."""
    from ...utils.atomic import atomic_write
    from .kitti import read_velodyne

    sid = f"{index:06d}"
    train = sceneflow / "training"
    disp0 = read_disparity(train / "disp_occ_0" / f"{sid}_10.png")
    disp1 = read_disparity(train / "disp_occ_1" / f"{sid}_10.png")
    oflow = read_optical_flow(train / "flow_occ" / f"{sid}_10.png")
    if not disp0.shape == disp1.shape == oflow.shape[:2]:
        raise ValueError(f"sample {sid}: disp_occ_0 {disp0.shape}, disp_occ_1 {disp1.shape} and flow_occ "
                         f"{oflow.shape[:2]} differ in size")
    cal = date_calibration(raw, date)
    bf = cal["baseline"] * cal["focal"]
    with np.errstate(divide="ignore"):
        p0 = lift(cal["P_rect_00"], bf / disp0)
        p1 = lift(cal["P_rect_00"], bf / disp1, oflow)
    with np.errstate(invalid="ignore"):
        flow_map = p1 - p0
    H, W = disp0.shape
    arrays = {}
    for k in range(4):
        path = raw / date / drive / "velodyne_points" / "data" / f"{frame + k:010d}.bin"
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing (frame f0+{k} of sample {sid})")
        pts = read_velodyne(path)[:, :3].astype(np.float64)
        pts = pts[pts[:, 0] > 0]
        uv = _project(cal["P_velo_to_img"], pts)
        r = np.round(uv)
        fov = (r[:, 1] < H) & (r[:, 1] >= 0) & (r[:, 0] < W) & (r[:, 0] >= 0)
        pts, uv = pts[fov], uv[fov]
        if k == 0:
            flow = window_flow(uv, flow_map, disp0 > 0, nearest=nearest)
        rect = _transform(cal["R_cam_to_rect"], _transform(cal["Tr_velo_to_cam"], pts))
        arrays[f"points{k + 1}"] = rect
    arrays["flow"] = flow
    arrays["mask"] = np.logical_not(np.isnan(flow[:, 0]))
    atomic_write(out, lambda f: np.savez_compressed(f, **arrays))  # as the released script


def sample_jobs(sceneflow: str | os.PathLike, raw: str | os.PathLike, out: str | os.PathLike,
                nearest: bool = False) -> tuple[list, list[tuple[str, str]]]:
    """The jobs of :func:`meteornet.data.real.jobs.run_jobs` for every mapped sample, and the
    skipped (unmapped) ones."""
    sceneflow, raw, out = Path(sceneflow), Path(raw), Path(out)
    mapping = read_mapping(sceneflow / "devkit" / "mapping" / "train_mapping.txt")
    jobs, skipped = [], []
    for i, m in enumerate(mapping):
        if m is None:
            skipped.append((f"{i:06d}", "no raw data in train_mapping.txt (an empty line)"))
            continue
        date, drive, frame = m
        jobs.append((f"{i:06d}", out / f"{i:06d}.npz", prepare_sample, (sceneflow, raw, i, date, drive, frame,
                                                                      out / f"{i:06d}.npz", nearest)))
    return jobs, skipped


# ----------------------------------------------------------------------------- prepare / check


def check_kitti_meteornet(root: str | os.PathLike) -> list[str]:
    """Problems of a folder of MeteorNet's multi-frame KITTI ``<id>.npz`` files."""
    root = Path(root)
    files = sorted(root.glob("*.npz")) if root.is_dir() else []
    if not files:
        return [f"{root}: no <id>.npz samples"]
    problems = [p for f in files for p in check_flow_file(f)]
    if len(files) <= 100:
        problems.append(f"{root}: {len(files)} samples; the paper's split trains on the first 100 and tests on the rest")
    return problems


def prepare_kitti_flow(raw: str | os.PathLike, out: str | os.PathLike, workers: int | None = None,
                       progress: bool | None = None, kitti_raw: str | os.PathLike | None = None,
                       nearest: bool = False) -> Summary:
    """The KITTI scene flow 2015 release (``raw``) and the KITTI raw drives (``kitti_raw``) ->
    MeteorNet's multi-frame ``out/<ID>.npz`` as ``gen_kitti_flow.py`` writes them (see
    :mod:`meteornet.data.real.kitti_flow`); read by ``data.name: kitti_meteornet``."""
    from .kitti_flow import sample_jobs

    if kitti_raw is None:
        raise ValueError("kitti_flow needs the KITTI raw drives too (--kitti-raw DIR with <date>/<drive>/velodyne_points)")
    raw, kitti_raw, out = Path(raw), Path(kitti_raw), Path(out)
    need_dir(raw, "scene flow release (devkit/, training/)")
    need_dir(kitti_raw, "KITTI raw drives folder (<date>/...)")
    jobs, skipped = sample_jobs(raw, kitti_raw, out, nearest)
    if not jobs:
        raise ValueError(f"{raw / 'devkit/mapping/train_mapping.txt'} maps no sample to the raw drives")
    out.mkdir(parents=True, exist_ok=True)
    s = run_jobs(jobs, workers, progress)
    s.skipped += skipped
    return s
