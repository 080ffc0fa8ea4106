"""Synthia 4D (paper Sec. 5.2, Table 3): raw SYNTHIA-SEQS -> point cloud frames -> samples.

Raw layout (one folder per sequence and weather, e.g. ``SYNTHIA-SEQS-01-DAWN``)::

    <SEQ>/CameraParams/intrinsics.txt                    focal, cx, cy (the original reads lines 1, 3, 5)
    <SEQ>/CameraParams/Stereo_Left/Omni_<V>/<FFFFFF>.txt 16 numbers: the 4x4 camera pose, column-major
    <SEQ>/Depth/Stereo_Left/Omni_<V>/<FFFFFF>.png        16-bit depth in cm
    <SEQ>/RGB/Stereo_Left/Omni_<V>/<FFFFFF>.png
    <SEQ>/GT/LABELS/Stereo_Left/Omni_<V>/<FFFFFF>.png    16-bit, class id in the first (red) channel

for the four views V = B, F, L, R. ``prepare`` (the original's recipe) back-projects every
pixel of each view, ``x = -(u - cx) / f * z``, ``y = (v - cy) / f * z``, ``z = depth / 100``
(depth: channel 0 in OpenCV's BGR order), moves it to world coordinates with the view's pose
(the transposed matrix with its translation negated, as the original), merges the views,
keeps the points within 25 m (Chebyshev) of the camera position ``center`` (the last view's
pose translation), drops Sky (1) and the two Reserved ids (13, 14), keeps 1 point in
``downsample`` (16, the released command's ``downsample_rate``) drawn with probability
proportional to their distance from ``center`` (thinning the dense near field) and farthest-point samples ``num_points`` (16,384) of them. Output:
``processed_pc/<SEQ>-<FFFFFF>.npz`` with ``pc (16384, 3)`` float32 world metres, ``rgb`` in
[0, 1], ``semantic`` raw ids (uint8) and ``center (3,)``, the original's released format.

Classes: raw ids 2..12 -> train labels 0..10 (Building, Road, Sidewalk, Fence, Vegetation,
Pole, Car, Traffic Sign, Pedestrian, Bicycle, Lanemarking), 15 -> 11 (Traffic Light), Void (0)
-> ignored. Splits (the paper's, from MinkowskiNet; by default exactly the frames of the original's
train_raw.txt / val_raw.txt / test_raw.txt): sequences 1, 2, 4 except the sunset, spring
and fog weathers train (19,888 frames), 05-FOG validation (815), 06-SUNSET and 06-SPRING
test (1,886); like the original (``trainval_raw.txt``) training takes train + 05-FOG
(20,703 frames) and there is no validation split, unless ``train_split="train"`` holds 05-FOG
out; a folder with fewer of them loads with a warning that says so; or user lists of ``<SEQ>/<frame>`` lines (``file_list``, where
``{split}`` is replaced by the split's name, e.g. ``lists/{split}_raw.txt``: the original's
train_raw.txt / val_raw.txt / test_raw.txt work as they are).

Loader (:class:`Synthia4D`): the frames t, t-1, ..., t-T+1 of the sample's sequence, oldest
first (a sequence start repeats its earliest available frame), ``num_points`` (8192) points
per frame drawn from the 16,384 (a function of seed, sample, frame), coordinates relative to
frame t's camera position (so the augmentation rotates, flips and scales about the car:
``augment: {rotate_z: 180, vertical_axis: 1, flip_x: true, scale: [0.8, 1.2],
scale_per_axis: false}``, the original's), ``features`` = rgb, ``labels (T, N)`` with Void
as ``ignore_index``. With ``flow_root`` (files ``<SEQ>-<FFFFFF>.npz`` holding
``backward_flow (16384, 3)``: the flow of each prepared point to the previous frame, e.g.
estimated by a FlowNet3D as in the paper) it also returns ``backward_flow`` for chained-flow
grouping.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

import os
import re
from pathlib import Path

import numpy as np
import torch
from ..params import known_params, need_root

VIEWS = ("Omni_B", "Omni_F", "Omni_L", "Omni_R")
CAMERA = "Stereo_Left"
CLASSES = ("building", "road", "sidewalk", "fence", "vegetation", "pole", "car", "traffic_sign", "pedestrian",
           "bicycle", "lanemarking", "traffic_light")
DROPPED_IDS = (1, 13, 14)  # Sky, Reserved, Reserved
VOID = 0
#: raw SYNTHIA class id -> train label (-1: Void, ignored; Sky / Reserved never reach the files)
RAW_TO_LABEL = np.array([-1, -1, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, -1, -1, 11], dtype=np.int64)
SPLITS = {
    "train": ("01-DAWN", "01-FALL", "01-NIGHT", "01-SUMMER", "01-WINTER", "01-WINTERNIGHT",
              "02-DAWN", "02-FALL", "02-NIGHT", "02-RAINNIGHT", "02-SOFTRAIN", "02-SUMMER", "02-WINTER",
              "04-DAWN", "04-FALL", "04-NIGHT", "04-RAINNIGHT", "04-SOFTRAIN", "04-SUMMER", "04-WINTER", "04-WINTERNIGHT"),
    "val": ("05-FOG",),
    "test": ("06-SPRING", "06-SUNSET"),
}
SPLIT_FRAMES = {"train": 19888, "val": 815, "test": 1886}  # the paper's counts
#: the frames of the released lists (xingyul/meteornet ``data_prep/{train,val,test}_raw.txt``),
#: per sequence: (first, last, frames between them that the list leaves out)
RELEASED_FRAMES: dict[str, dict[str, tuple[int, int, tuple[int, ...]]]] = {
    "train": {"01-DAWN": (0, 1450, ()), "01-FALL": (0, 1170, ()), "01-NIGHT": (0, 934, ()), "01-SUMMER": (0, 943, ()),
              "01-WINTER": (0, 1026, ()), "01-WINTERNIGHT": (0, 963, ()), "02-DAWN": (0, 940, ()), "02-FALL": (0, 741, ()),
              "02-NIGHT": (1, 719, ()), "02-RAINNIGHT": (0, 822, ()), "02-SOFTRAIN": (0, 1003, ()), "02-SUMMER": (0, 887, ()),
              "02-WINTER": (0, 1023, (897, 968)), "04-DAWN": (0, 849, ()), "04-FALL": (0, 910, ()), "04-NIGHT": (0, 812, ()),
              "04-RAINNIGHT": (0, 1114, ()), "04-SOFTRAIN": (0, 935, ()), "04-SUMMER": (0, 900, (592,)),
              "04-WINTER": (0, 946, ()), "04-WINTERNIGHT": (0, 784, ())},
    "val": {"05-FOG": (0, 814, ())},
    "test": {"06-SPRING": (0, 1044, ()), "06-SUNSET": (0, 841, (477,))},
}


def released_split(split: str) -> set[tuple[str, int]]:
    """The (sequence, frame) pairs of the original's list for ``split`` (train / val / test)."""
    out = set()
    for tail, (first, last, gaps) in RELEASED_FRAMES[split].items():
        out |= {(f"SYNTHIA-SEQS-{tail}", f) for f in range(first, last + 1) if f not in gaps}
    return out
NAME = re.compile(r"^(SYNTHIA-SEQS-\d{2}-[A-Z]+)-(\d{6})\.npz$")


def _cv2():
    try:
        import cv2
    except ImportError:
        raise ImportError("reading SYNTHIA's 16-bit PNGs needs OpenCV: pip install 'meteornet[synthia]' "
                          "(opencv-python-headless)") from None
    return cv2


def read_png(path: Path, channels: int = 3) -> np.ndarray:
    """A PNG at its stored bit depth (OpenCV's BGR channel order); errors name the file."""
    img = _cv2().imread(str(path), -1)  # cv2.IMREAD_UNCHANGED
    if img is None:
        raise ValueError(f"{path}: missing or not a readable PNG")
    if img.ndim != 3 or img.shape[2] < channels:
        raise ValueError(f"{path}: expected a {channels}-channel PNG, got shape {img.shape}")
    return img


def read_intrinsics(path: Path) -> tuple[float, float, float]:
    vals = [float(v) for v in Path(path).read_text().split()]
    if len(vals) == 5:  # focal, 0, cx, 0, cy: the original reads lines 1, 3 and 5
        return vals[0], vals[2], vals[4]
    if len(vals) == 3:
        return vals[0], vals[1], vals[2]
    raise ValueError(f"{path}: expected focal, cx, cy (3 or 5 numbers), got {len(vals)}")


def read_pose(path: Path) -> np.ndarray:
    """The 4x4 camera-to-world matrix of a pose file (16 numbers, column-major), with the
    translation negated as the original code does."""
    vals = np.array([float(v) for v in Path(path).read_text().split()])
    if vals.size != 16:
        raise ValueError(f"{path}: a pose holds 16 numbers, got {vals.size}")
    m = vals.reshape(4, 4).T.copy()
    m[:3, 3] *= -1
    return m


def view_points(seq_dir: Path, view: str, frame: int, intrinsics: tuple[float, float, float]):
    """World points ``(H*W, 3)``, rgb uint8 ``(H*W, 3)``, raw ids ``(H*W,)`` and the pose of one view."""
    name = f"{frame:06d}.png"
    depth = read_png(seq_dir / "Depth" / CAMERA / view / name)[:, :, 0].astype(np.float64) / 100.0
    rgb = read_png(seq_dir / "RGB" / CAMERA / view / name)[:, :, 2::-1]
    ids = read_png(seq_dir / "GT" / "LABELS" / CAMERA / view / name)[:, :, 2]
    if not depth.shape == rgb.shape[:2] == ids.shape:
        raise ValueError(f"{seq_dir} {view} {name}: depth {depth.shape}, rgb {rgb.shape[:2]} and labels {ids.shape} differ in size")
    f, cx, cy = intrinsics
    v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
    cam = np.stack([-(u - cx) / f * depth, (v - cy) / f * depth, depth], -1).reshape(-1, 3)
    pose = read_pose(seq_dir / "CameraParams" / CAMERA / view / f"{frame:06d}.txt")
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    return world, rgb.reshape(-1, 3), ids.reshape(-1).astype(np.int64), pose


def split_of(seq: str) -> str | None:
    tail = seq.removeprefix("SYNTHIA-SEQS-")
    for split, names in SPLITS.items():
        if tail in names:
            return split
    return None


def read_file_list(path: Path) -> list[tuple[str, int]]:
    """(sequence, frame) of a user list: ``SEQ/FFFFFF``, ``SEQ-FFFFFF`` or ``SEQ/.../FFFFFF.png``
    per line (the original's train_raw.txt form works too)."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        v = line.split()[0] if line.split() else ""
        if not v:
            continue
        m = re.match(r"^(SYNTHIA-SEQS-\d{2}-[A-Z]+)[/-](?:.*/)?(\d+)(?:\.\w+)?$", v)
        if not m:
            raise ValueError(f"{path}:{n}: expected SYNTHIA-SEQS-XX-WEATHER/<frame>, got {v[:60]!r}")
        out.append((m.group(1), int(m.group(2))))
    return out


class Synthia4D(torch.utils.data.Dataset):
    """Samples of a prepared Synthia folder (see the module docstring)."""

    def __init__(self, root: str | os.PathLike, split: str, num_frames: int, num_points: int = 8192, seed: int = 0,
                 file_list: str | os.PathLike | None = None, flow_root: str | os.PathLike | None = None,
                 ignore_index: int = -1, rgb: bool = True, train_split: str = "trainval"):
        if train_split not in ("trainval", "train"):
            raise ValueError(f"train_split must be 'trainval' (train + 05-FOG, the original's trainval_raw.txt) or "
                             f"'train' (05-FOG held out for validation), got {train_split!r}")
        self.train_split = train_split
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"Synthia folder {self.root} does not exist")
        present = {}
        for f in self.root.glob("*.npz"):
            m = NAME.match(f.name)
            if m:
                present[(m.group(1), int(m.group(2)))] = f
        if file_list is not None:
            file_list = str(file_list).replace("{split}", split)  # e.g. lists/{split}_raw.txt, one list per split
            keys = read_file_list(Path(file_list))
            missing = [k for k in keys if k not in present]
            if missing:
                raise FileNotFoundError(f"{len(missing)} frame(s) of {file_list} are not in {self.root}, e.g. {missing[0][0]}-{missing[0][1]:06d}.npz")
        else:
            if split not in SPLITS:
                raise ValueError(f"split must be train, val or test, got {split!r}")
            listed = released_split(split)
            if split == "train" and train_split == "trainval":
                listed |= released_split("val")  # the original trains on trainval_raw.txt
            elif split == "val" and train_split == "trainval":
                raise ValueError("05-FOG (the val split) is training data with train_split='trainval' (the original's "
                                 "trainval_raw.txt); set data.params.train_split=train to hold it out")
            keys = sorted(k for k in present if k in listed)
            if not keys:
                raise ValueError(f"{self.root} holds no frames of the {split} sequences ({', '.join(SPLITS[split])})")
            if len(keys) < len(listed):
                import warnings

                name = "trainval" if split == "train" and train_split == "trainval" else split
                warnings.warn(f"{self.root} holds {len(keys)} of the {len(listed)} frames of the paper's {name} split; "
                              "its scores are not comparable with the paper's", stacklevel=2)
        self.keys, self.present = keys, present
        self.num_frames, self.num_points, self.seed, self.ignore_index, self.rgb = num_frames, num_points, seed, ignore_index, rgb
        self.flow_root = Path(flow_root) if flow_root else None

    def __len__(self) -> int:
        return len(self.keys)

    def _frames(self, i: int) -> list[tuple[str, int]]:
        seq, t = self.keys[i]
        out, last = [], (seq, t)
        for d in range(self.num_frames):
            k = (seq, t - d)
            if k in self.present:
                last = k
            out.append(last)  # a sequence start repeats its earliest available frame
        return out[::-1]

    def _read(self, key: tuple[str, int]) -> dict[str, np.ndarray]:
        from ..formats.point_files import naming_file

        path = self.present[key]
        with naming_file(path), np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("pc", "rgb", "semantic", "center") if k not in z.files]
            if missing:
                raise ValueError(f"{path} lacks key(s) {', '.join(missing)} (it has {', '.join(z.files)})")
            d = {k: np.asarray(z[k]) for k in ("pc", "rgb", "semantic", "center")}
        n = len(d["pc"])
        if d["pc"].shape != (n, 3) or d["rgb"].shape != (n, 3) or d["semantic"].shape != (n,) or d["center"].shape != (3,):
            raise ValueError(f"{path}: pc {d['pc'].shape}, rgb {d['rgb'].shape}, semantic {d['semantic'].shape}, center "
                             f"{d['center'].shape} do not fit together")
        if not np.isfinite(d["pc"]).all():
            raise ValueError(f"{path}: pc holds NaN or inf")
        if d["semantic"].max(initial=0) >= len(RAW_TO_LABEL):
            raise ValueError(f"{path}: semantic ids above {len(RAW_TO_LABEL) - 1}")
        if self.flow_root is not None:
            fp = self.flow_root / path.name
            if not fp.exists():
                raise FileNotFoundError(f"{fp}: no backward flow for {path.name} (flow_root)")
            with naming_file(fp), np.load(fp, allow_pickle=False) as z:
                if "backward_flow" not in z.files or z["backward_flow"].shape != (n, 3):
                    raise ValueError(f"{fp}: needs backward_flow of shape ({n}, 3)")
                d["backward_flow"] = np.asarray(z["backward_flow"], np.float32)
        return d

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.get_epoch(i, None)

    def get_epoch(self, i: int, epoch: int | None) -> dict[str, torch.Tensor]:
        """Sample ``i`` with the point subsets of ``epoch`` (None: the fixed ones)."""
        from ..pipeline.sampling import point_rng, resample_indices

        if not 0 <= i < len(self.keys):
            raise IndexError(f"sample {i} out of range for {len(self.keys)} samples")
        frames = self._frames(i)
        data = [self._read(k) for k in frames]
        center = data[-1]["center"].astype(np.float64)
        pts, feats, labs, bflow = [], [], [], []
        for t, d in enumerate(data):
            idx = resample_indices(len(d["pc"]), self.num_points, point_rng(self.seed, i, t, epoch))
            pts.append(d["pc"][idx] - center)
            feats.append(d["rgb"][idx])
            lab = RAW_TO_LABEL[d["semantic"][idx].astype(np.int64)]
            labs.append(np.where(lab < 0, self.ignore_index, lab))
            if "backward_flow" in d:
                # a repeated frame (sequence start) stands still: its flow to "the previous frame" is itself
                same = t > 0 and frames[t] == frames[t - 1]
                bflow.append(np.zeros((self.num_points, 3), np.float32) if same else d["backward_flow"][idx])
        item = {"points": torch.from_numpy(np.stack(pts).astype(np.float32)),
                "labels": torch.from_numpy(np.stack(labs)), "sequence_id": torch.tensor(i)}
        if self.rgb:
            item["features"] = torch.from_numpy(np.stack(feats).astype(np.float32))
        if bflow:
            item["backward_flow"] = torch.from_numpy(np.stack(bflow))
        return item

    def describe(self) -> dict:
        return {"class": "Synthia4D", "root": str(self.root), "frames": len(self.keys), "num_points": self.num_points}


# ----------------------------------------------------------------------------- builder


def build_synthia(cfg: "DataConfig", split: str, num_frames: int):
    """The ``synthia`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .synthia import Synthia4D

    return Synthia4D(need_root(cfg), split, num_frames, seed=cfg.data_seed, ignore_index=cfg.ignore_index,
                     **known_params(cfg, {"num_points", "file_list", "flow_root", "rgb", "train_split"}))
