"""Scene-flow datasets in their released on-disk formats, as flow samples for the engine.

Two evaluation protocols are in use and are easy to confuse; every dataset here names its
own in ``protocol``, and ``meteornet eval`` prints it:

* **FlowNet3D-style** (FlowNet3D, MeteorNet): FlyingThings3D ``.npz`` with ``points1,
  points2, color1, color2, flow, valid_mask1`` (frame 2 sampled independently: no exact
  correspondences; occluded points masked); KITTI ``.npz`` with ``pos1, pos2, gt`` (ground
  kept); MeteorNet's multi-frame KITTI ``.npz`` with ``points1..points4``, ``flow`` (frame
  1 -> 2) and ``mask``.
* **HPLFlowNet-style** (HPLFlowNet, PointPWC-Net, ...): one folder per sample with
  ``pc1.npy`` and ``pc2.npy`` where ``pc2`` holds the *corresponding* points moved by the
  flow (``flow = pc2 - pc1``), no occlusion; points farther than ``depth_cut`` (35 m) in
  either frame are dropped, and for KITTI the ground (``y < -1.4``, camera coordinates) is
  removed by its preprocessing.

Frame order of the samples: time order, the flow is that of frame ``T-2`` to frame ``T-1``
(:class:`meteornet.models.SceneFlowNet`'s convention, ``reference = "second_last"``), except
for MeteorNet's KITTI files (``reference = "last"``, see :class:`KITTIMultiFrame`): their
``points1..points4`` are the raw LiDAR frames f0, f0+1, f0+2, f0+3 and ``flow`` is the motion
of f0's points towards f0+1, so the only physically consistent order with past frames is
time reversed: f0+3, f0+2, f0+1, f0 as t-3 .. t, the target being the flow of the newest
frame t (f0) towards t-1 (f0+1). A dataset's ``reference`` must match the model's
(``model.reference``). Each frame is resampled to ``num_points`` (without replacement, or
with repeats when it has fewer), as a function of (seed, sample, frame); for training also of
the epoch (a fresh subset each epoch, as the originals draw on every read; ``data.resample:
fixed`` keeps one).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

import os
from pathlib import Path

import numpy as np
import torch

from ..formats.point_files import naming_file
from ..pipeline.sampling import point_rng, resample_indices
from ..params import known_params, need_root


def _load_npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    with naming_file(path), np.load(path, allow_pickle=False) as z:
        missing = [k for k in keys if k not in z.files]
        if missing:
            raise ValueError(f"{path} lacks key(s) {', '.join(missing)} (it has {', '.join(z.files)})")
        return {k: np.asarray(z[k]) for k in keys}


def _check_points(path: Path, name: str, a: np.ndarray) -> np.ndarray:
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ValueError(f"{path}: {name} must be (N, 3) with N > 0, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{path}: {name} holds NaN or inf")
    return a.astype(np.float32)


def _masked_flow(path: Path, flow: np.ndarray, mask: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``flow`` and boolean ``mask`` of the reference frame ``ref``. MeteorNet's
    ``gen_kitti_flow.py`` leaves ``flow`` NaN wherever ``mask`` is False (no ground truth
    there): those rows are not scored and become 0; NaN / inf where ``mask`` is True is refused."""
    if flow.ndim != 2 or flow.shape != (len(ref), 3) or mask.shape != (len(ref),):
        raise ValueError(f"{path}: flow {flow.shape} / mask {mask.shape} do not match points1 {ref.shape}")
    if mask.dtype != bool and not np.isin(mask, (0, 1)).all():
        raise ValueError(f"{path}: mask must be boolean (or 0 / 1), got values {np.unique(mask)[:5]}")
    mask = mask.astype(bool)
    flow = flow.astype(np.float32)
    bad = ~np.isfinite(flow).all(axis=1)
    if (bad & mask).any():
        i = int(np.flatnonzero(bad & mask)[0])
        raise ValueError(f"{path}: flow holds NaN or inf where mask is True ({int((bad & mask).sum())} rows, "
                         f"first row {i})")
    return np.where(bad[:, None], np.float32(0), flow), mask


class _FlowFiles(torch.utils.data.Dataset):
    protocol = ""
    #: which frame the flow belongs to: "second_last" (T-2, towards T-1) or "last" (T-1, towards T-2)
    reference = "second_last"
    #: the fixed (evaluation) subset: "random" (seeded) or "first" (the file's first num_points, FlowNet3D's test rule)
    eval_sampling = "random"

    def __init__(self, files: list[Path], num_points: int, seed: int, num_frames: int):
        if not files:
            raise ValueError(f"{type(self).__name__}: no sample files found")
        self.files, self.num_points, self.seed, self.num_frames = files, num_points, seed, num_frames

    def __len__(self) -> int:
        return len(self.files)

    def read(self, i: int) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """frames in time order [(N_t, 3)], flow (N_ref, 3), mask (N_ref,) of the reference frame."""
        raise NotImplementedError

    def read_features(self, i: int) -> list[np.ndarray] | None:
        """Per-point input features of every frame in time order [(N_t, C)], or None."""
        return None

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.get_epoch(i, None)

    def get_epoch(self, i: int, epoch: int | None) -> dict[str, torch.Tensor]:
        """Sample ``i`` with the point subsets of ``epoch`` (None: the fixed ones)."""
        if not 0 <= i < len(self.files):
            raise IndexError(f"sample {i} out of range for {len(self.files)} samples")
        frames, flow, mask, *rest = self.read(i)
        backward = rest[0][len(frames) - self.num_frames :] if rest and rest[0] is not None else None
        frames = frames[len(frames) - self.num_frames :]
        ref = self.num_frames - (1 if self.reference == "last" else 2)
        feats = self.read_features(i)
        feats = None if feats is None else feats[len(feats) - self.num_frames :]
        pts, bflow, out_flow, out_mask, out_feats = [], [], None, None, []
        for t, f in enumerate(frames):
            if epoch is None and self.eval_sampling == "first" and len(f) >= self.num_points:
                idx = np.arange(self.num_points)
            else:
                idx = resample_indices(len(f), self.num_points, point_rng(self.seed, i, t, epoch))
            pts.append(f[idx])
            if feats is not None:
                out_feats.append(feats[t][idx])
            if backward is not None:
                bflow.append(np.zeros((self.num_points, 3), np.float32) if backward[t] is None else backward[t][idx])
            if t == ref:
                out_flow, out_mask = flow[idx], mask[idx]
        item = {"points": torch.from_numpy(np.stack(pts)), "flow": torch.from_numpy(out_flow.astype(np.float32)),
                "mask": torch.from_numpy(out_mask.astype(bool)), "sequence_id": torch.tensor(i)}
        if backward is not None:
            item["backward_flow"] = torch.from_numpy(np.stack(bflow).astype(np.float32))
        if feats is not None:
            item["features"] = torch.from_numpy(np.stack(out_feats).astype(np.float32))
        return item

    def describe(self) -> dict:
        return {"class": type(self).__name__, "files": len(self.files), "protocol": self.protocol,
                "reference": self.reference}


#: FlyingThings3D files of FlowNet3D's release that its loader leaves out (NaN values)
KNOWN_BAD_FT3D = ("TRAIN_C_0140_left_0006-0",)


class FlyingThings3DFlowNet3D(_FlowFiles):
    """FlowNet3D's FlyingThings3D ``.npz`` files (``root/TRAIN*.npz``, ``root/TEST*.npz``).
    With ``color=True`` the items carry ``features (2, N, 3)``: ``color1`` / ``color2`` / 255
    (the files hold 0..255, FlowNet3D's loader divides), which FlowNet3D feeds its first layer.
    The one file of the release with NaN values (``KNOWN_BAD_FT3D``) is left out, as FlowNet3D's
    loader does, with a warning that names it (``skip_known_bad=False`` keeps it). The fixed
    (evaluation) subset is each frame's first ``num_points`` points, FlowNet3D's test rule
    (``eval_sampling="random"``: a seeded random subset); training draws a new one each epoch."""

    protocol = "FlowNet3D-style (independent samples, occlusion mask)"

    def __init__(self, root: str | os.PathLike, split: str, num_points: int = 2048, seed: int = 0, color: bool = False,
                 skip_known_bad: bool = True, eval_sampling: str = "first"):
        if eval_sampling not in ("first", "random"):
            raise ValueError(f"eval_sampling must be 'first' (FlowNet3D's test rule) or 'random', got {eval_sampling!r}")
        self.eval_sampling = eval_sampling
        root = Path(root)
        prefix = "TRAIN" if split == "train" else "TEST"
        files = sorted(root.glob(f"{prefix}*.npz"))
        if skip_known_bad:
            bad = [f for f in files if any(b in f.name for b in KNOWN_BAD_FT3D)]
            if bad:
                import warnings

                warnings.warn(f"leaving out {', '.join(f.name for f in bad)}: the known bad file(s) of FlowNet3D's "
                              "FlyingThings3D release (NaN values), as FlowNet3D's loader does", stacklevel=2)
                files = [f for f in files if f not in bad]
        super().__init__(files, num_points, seed, 2)
        self.color = bool(color)

    def read_features(self, i):
        if not self.color:
            return None
        p = self.files[i]
        z = _load_npz(p, ("points1", "points2", "color1", "color2"))
        out = []
        for pk, ck in (("points1", "color1"), ("points2", "color2")):
            c = np.asarray(z[ck], dtype=np.float32) / np.float32(255)  # FlowNet3D: color / 255
            if c.shape != (len(z[pk]), 3):
                raise ValueError(f"{p}: {ck} has shape {c.shape}, expected ({len(z[pk])}, 3) like {pk}")
            if not np.isfinite(c).all():
                raise ValueError(f"{p}: {ck} holds NaN or inf")
            out.append(c)
        return out

    def read(self, i):
        p = self.files[i]
        z = _load_npz(p, ("points1", "points2", "flow", "valid_mask1"))
        p1, p2 = _check_points(p, "points1", z["points1"]), _check_points(p, "points2", z["points2"])
        flow = _check_points(p, "flow", z["flow"])
        if len(flow) != len(p1) or len(z["valid_mask1"]) != len(p1):
            raise ValueError(f"{p}: flow {flow.shape} / valid_mask1 {z['valid_mask1'].shape} do not match points1 {p1.shape}")
        return [p1, p2], flow, z["valid_mask1"].astype(bool)


class KITTIFlowNet3D(_FlowFiles):
    """FlowNet3D's KITTI scene flow ``.npz`` files (``pos1, pos2, gt``); samples sorted by
    name, ``split`` "test" = all (FlowNet3D evaluates on all 150), or a list of names."""

    protocol = "FlowNet3D-style (KITTI, ground kept)"

    def __init__(self, root: str | os.PathLike, split: str = "test", num_points: int = 16384, seed: int = 0,
                 names: list[str] | None = None):
        files = sorted(Path(root).glob("*.npz"))
        if names is not None:
            files = [f for f in files if f.stem in set(names)]
        super().__init__(files, num_points, seed, 2)

    def read(self, i):
        p = self.files[i]
        z = _load_npz(p, ("pos1", "pos2", "gt"))
        p1, p2, gt = (_check_points(p, k, z[k]) for k in ("pos1", "pos2", "gt"))
        if len(gt) != len(p1):
            raise ValueError(f"{p}: gt {gt.shape} does not match pos1 {p1.shape}")
        return [p1, p2], gt, np.ones(len(p1), bool)


class MultiFrameFiles(_FlowFiles):
    """MeteorNet's multi-frame ``.npz`` (``points1..points4``, ``flow``, ``mask`` of
    ``points1``; optionally ``backward_flow1`` / ``backward_flow3``, the flow of frames t and
    t-1 to their predecessors, for chained-flow grouping)."""

    frame_keys = ("points4", "points3", "points1", "points2")  # t-2, t-1, t (reference), t+1
    backward_keys: tuple[str | None, ...] = (None, "backward_flow3", "backward_flow1", None)  # t-2's predecessor is not in the sample
    ref_key = "points1"  # the frame ``flow`` and ``mask`` belong to

    def read(self, i):
        p = self.files[i]
        z = _load_npz(p, (*self.frame_keys, "flow", "mask"))
        frames = [_check_points(p, k, z[k]) for k in self.frame_keys]
        flow, mask = _masked_flow(p, z["flow"], z["mask"], frames[self.frame_keys.index(self.ref_key)])
        backward = None
        with np.load(p, allow_pickle=False) as zz:
            if any(self.backward_keys) and all(k in zz.files for k in self.backward_keys if k):
                backward = []
                for k, f in zip(self.backward_keys, frames):
                    if k is None:
                        backward.append(None)
                        continue
                    b = _check_points(p, k, zz[k])
                    if b.shape != f.shape:
                        raise ValueError(f"{p}: {k} {b.shape} does not match its frame {f.shape}")
                    backward.append(b)
        return frames, flow, mask, backward


class KITTIMultiFrame(MultiFrameFiles):
    """MeteorNet's multi-frame KITTI scene flow ``<id>.npz`` (``gen_kitti_flow.py``): 150
    samples; the paper trains on the first 100 (by name) and tests on the last 50
    (``split``), or pass ``names``.

    The files hold the raw LiDAR frames f0 .. f0+3 as ``points1 .. points4`` and the motion of
    f0's points towards f0+1 as ``flow`` (NaN where ``mask`` is False). The items are in
    reversed time, newest last: ``points4, points3, points2, points1`` (f0+3, f0+2, f0+1, f0)
    as frames t-3 .. t; the target is the flow of frame t (f0) towards frame t-1 (f0+1), the
    convention of ``model.reference=last``. With T frames the last T are taken, so T = 2 is
    FlowNet3D's pair (f0 -> f0+1) and T = 3, 4 add the frames the script extracted after it.
    The paper's KITTI figure labels these frames t-3 .. t and draws "frame t-3 + estimated
    flow" over frame t-2, i.e. flow from the first raw frame to the second, as here."""

    protocol = "FlowNet3D-style (MeteorNet multi-frame KITTI, frames in reversed time)"
    frame_keys = ("points4", "points3", "points2", "points1")  # f0+3, f0+2, f0+1, f0 = t-3 .. t
    backward_keys = (None, None, None, None)  # the files hold no backward flow
    reference = "last"

    def __init__(self, root: str | os.PathLike, split: str, num_frames: int = 3, num_points: int = 16384, seed: int = 0,
                 names: list[str] | None = None, num_train: int = 100):
        if not 2 <= num_frames <= 4:
            raise ValueError(f"MeteorNet's KITTI files hold 4 frames: num_frames must be 2..4, got {num_frames}")
        files = sorted(Path(root).glob("*.npz"))
        if names is not None:
            files = [f for f in files if f.stem in set(names)]
        elif split == "train":
            files = files[:num_train]
        else:
            files = files[num_train:]
        super().__init__(files, num_points, seed, num_frames)


class FlyingThings3DMultiFrame(MultiFrameFiles):
    """4-frame FlyingThings3D samples made by ``meteornet data prepare flyingthings3d``
    (``root/train/*.npz``, ``root/test/*.npz``; see :mod:`meteornet.data.real.flyingthings3d`)."""

    protocol = "FlowNet3D-style (MeteorNet multi-frame FlyingThings3D: independent samples, occlusion mask)"

    def __init__(self, root: str | os.PathLike, split: str, num_frames: int = 4, num_points: int = 8192, seed: int = 0):
        if not 2 <= num_frames <= 4:
            raise ValueError(f"the prepared FlyingThings3D samples hold 4 frames: num_frames must be 2..4, got {num_frames}")
        folder = Path(root) / ("train" if split == "train" else "test")
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder} does not exist (made by `meteornet data prepare flyingthings3d`)")
        super().__init__(sorted(folder.glob("*.npz")), num_points, seed, num_frames)


# ----------------------------------------------------------------------------- builder


def build_flyingthings3d_flownet3d(cfg: "DataConfig", split: str, num_frames: int):
    """The ``flyingthings3d_flownet3d`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .scene_flow_files import FlyingThings3DFlowNet3D

    if num_frames != 2:
        raise ValueError("FlowNet3D's FlyingThings3D files hold 2 frames: num_frames must be 2")
    return FlyingThings3DFlowNet3D(need_root(cfg), split, seed=cfg.data_seed, **known_params(cfg, {"num_points", "color", "skip_known_bad", "eval_sampling"}))


def build_kitti_flownet3d(cfg: "DataConfig", split: str, num_frames: int):
    """The ``kitti_flownet3d`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .scene_flow_files import KITTIFlowNet3D

    if num_frames != 2:
        raise ValueError("FlowNet3D's KITTI files hold 2 frames: num_frames must be 2")
    return KITTIFlowNet3D(need_root(cfg), split, seed=cfg.data_seed, **known_params(cfg, {"num_points", "names"}))


def build_kitti_meteornet(cfg: "DataConfig", split: str, num_frames: int):
    """The ``kitti_meteornet`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .scene_flow_files import KITTIMultiFrame

    return KITTIMultiFrame(need_root(cfg), split, num_frames, seed=cfg.data_seed,
                           **known_params(cfg, {"num_points", "names", "num_train"}))


def build_flyingthings3d_meteornet(cfg: "DataConfig", split: str, num_frames: int):
    """The ``flyingthings3d_meteornet`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .scene_flow_files import FlyingThings3DMultiFrame

    return FlyingThings3DMultiFrame(need_root(cfg), split, num_frames, seed=cfg.data_seed, **known_params(cfg, {"num_points"}))
