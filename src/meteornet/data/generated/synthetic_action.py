"""Embedded action recognition data: an articulated figure performing one of 14 actions.

The figure is a skeleton of 16 joints (pelvis, chest, neck, head; shoulders, elbows,
wrists, hips, knees, ankles on both sides) whose limbs and torso are capsules and whose
head is a sphere; every frame samples ``num_points`` points anew from that surface (area-weighted)
and adds Gaussian noise. A pose is a function of the action's progress ``p`` in [0, 1];
each sequence draws a body size, a speed and a start phase (so the progress covered
differs), a position on the floor and a viewpoint (rotation about the vertical axis).

Actions (``ACTIONS``): four pairs hold the same poses in opposite order, so a single frame,
or a model blind to frame order, cannot tell the two apart: raise / lower right arm,
raise / lower left arm, squat down / stand up, bend forward / straighten up; and six more:
wave, clap, kick, walk in place, jumping jack, punch.

Coordinates are in the units of the MSRAction3D loader (depth in millimetres / 300, so a
1.7 m figure is 5.7 units tall), so that ``meteornet_cls``'s radii apply unchanged.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..section import DataConfig

from dataclasses import dataclass

import numpy as np
import torch

from .base import GeneratedSequences
from ..params import dataclass_params, split_size
from ..pipeline.wrappers import Clips, MemoryCache

ACTIONS = (
    "raise_right_arm", "lower_right_arm", "raise_left_arm", "lower_left_arm",
    "squat_down", "stand_up", "bend_forward", "straighten_up",
    "wave", "clap", "kick", "walk_in_place", "jumping_jack", "punch",
)
#: pairs of actions made of the same poses in opposite order
REVERSED_PAIRS = ((0, 1), (2, 3), (4, 5), (6, 7))
UNITS = 1000.0 / 300.0  # metres -> MSRAction3D loader units


@dataclass(frozen=True)
class ActionConfig:
    num_frames: int = 12
    num_points: int = 512
    noise: float = 0.01  # metres
    size_range: tuple[float, float] = (0.85, 1.15)
    speed_range: tuple[float, float] = (0.7, 1.0)  # share of the action covered by the clip


def _angles(action: int, p: np.ndarray) -> dict[str, np.ndarray]:
    """Joint angles (radians) at progress p (T,). Shoulders: raise about the side axis
    (abduction) and forward (flexion); elbows, hips and knees flex; spine bends."""
    z = np.zeros_like(p)
    a = {k: z.copy() for k in ("rs_abd", "rs_flex", "re", "ls_abd", "ls_flex", "le", "rh", "rk", "lh", "lk", "spine", "squat")}
    up = np.where(action in (1, 3, 5, 7), 1 - p, p)  # the reversed member of each pair
    wave = np.sin(2 * np.pi * 2 * p)
    if action in (0, 1):
        a["rs_abd"] = 2.6 * up
    elif action in (2, 3):
        a["ls_abd"] = 2.6 * up
    elif action in (4, 5):
        a["squat"] = up
    elif action in (6, 7):
        a["spine"] = 1.3 * up
    elif action == 8:  # wave: right arm up, forearm swinging
        a["rs_abd"] = z + 2.3
        a["re"] = 0.6 + 0.5 * wave
    elif action == 9:  # clap: both arms forward, hands meeting and parting
        a["r_horiz"] = a["l_horiz"] = 0.05 + 0.8 * (0.5 + 0.5 * wave)
        a["re"] = a["le"] = z + 0.3
    elif action == 10:  # kick: right leg forward and back
        a["rh"] = 1.3 * np.sin(np.pi * p)
    elif action == 11:  # walk in place
        a["rh"] = 0.7 * np.clip(wave, 0, None)
        a["lh"] = 0.7 * np.clip(-wave, 0, None)
        a["rk"], a["lk"] = 1.2 * a["rh"], 1.2 * a["lh"]
    elif action == 12:  # jumping jack
        s = 0.5 + 0.5 * wave
        a["rs_abd"] = a["ls_abd"] = 2.6 * s
        a["rh"] = a["lh"] = z
        a["legs_apart"] = 0.35 * s
    elif action == 13:  # punch: the right fist goes forward from the chest and back
        a["rs_flex"] = 0.4 + 1.1 * np.sin(np.pi * p)
        a["re"] = 2.0 * (1 - np.sin(np.pi * p))
    return a


def _skeleton(action: int, p: np.ndarray, size: float) -> np.ndarray:
    """Joint positions (T, 14, 3) in metres, figure facing +y, z up, feet at z = 0."""
    T = len(p)
    ang = _angles(action, p)
    squat = ang["squat"]
    s = size
    L = {"thigh": 0.45 * s, "shin": 0.45 * s, "upper": 0.3 * s, "fore": 0.28 * s, "spine": 0.5 * s, "neck": 0.1 * s}
    pelvis = np.stack([np.zeros(T), np.zeros(T), (L["thigh"] + L["shin"]) * (1 - 0.45 * squat)], 1)
    spine = ang["spine"]
    chest = pelvis + np.stack([np.zeros(T), L["spine"] * np.sin(spine), L["spine"] * np.cos(spine)], 1)
    neck = chest + np.stack([np.zeros(T), L["neck"] * np.sin(spine), L["neck"] * np.cos(spine)], 1)
    head = neck + np.stack([np.zeros(T), 0.12 * s * np.sin(spine), 0.12 * s * np.cos(spine)], 1)
    joints = [pelvis, chest, neck, head]
    for side, sx in (("r", 1.0), ("l", -1.0)):
        shoulder = chest + np.array([sx * 0.2 * s, 0, -0.05 * s])
        abd, flex, elbow = ang[f"{side}s_abd"], ang[f"{side}s_flex"], ang[f"{side}e"]
        # upper arm direction: hanging down, rotated outwards (abduction) and forwards (flexion)
        d1 = np.stack([sx * np.sin(abd) * np.cos(flex), np.sin(flex), -np.cos(abd) * np.cos(flex)], 1)
        if f"{side}_horiz" in ang:  # arm held forward at shoulder height, swung outwards
            h = ang[f"{side}_horiz"]
            d1 = np.stack([sx * np.sin(h), np.cos(h), np.zeros(T)], 1)
        d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
        elbow_p = shoulder + L["upper"] * d1
        # the forearm bends forwards, or upwards when the upper arm already points forwards
        fwd, upv = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
        ref = np.where((np.abs(d1 @ fwd) < 0.9)[:, None], fwd, upv)
        bend = ref - (ref * d1).sum(1, keepdims=True) * d1
        bend /= np.linalg.norm(bend, axis=1, keepdims=True)
        d2 = d1 * np.cos(elbow)[:, None] + bend * np.sin(elbow)[:, None]
        wrist = elbow_p + L["fore"] * d2
        hip = pelvis + np.array([sx * 0.1 * s, 0, 0])
        apart = ang.get("legs_apart", np.zeros(T))
        hf, kf = ang[f"{side}h"] + 0.9 * squat, ang[f"{side}k"] + 1.8 * squat
        t1 = np.stack([sx * np.sin(apart), np.sin(hf) * np.cos(apart), -np.cos(hf) * np.cos(apart)], 1)
        knee = hip + L["thigh"] * t1
        shin_angle = hf - kf
        t2 = np.stack([sx * np.sin(apart), np.sin(shin_angle) * np.cos(apart), -np.cos(shin_angle) * np.cos(apart)], 1)
        ankle = knee + L["shin"] * t2
        joints += [shoulder, elbow_p, wrist, hip, knee, ankle]
    out = np.stack(joints, 1)  # (T, 16, 3)
    out[..., 2] -= np.minimum(out[:, 9, 2], out[:, 15, 2])[:, None]  # the lower foot stands on the floor
    return out


_LIMBS = ((2, 3), (4, 5), (5, 6), (10, 11), (11, 12), (7, 8), (8, 9), (13, 14), (14, 15), (0, 1), (1, 2))
_RADII = (0.05, 0.045, 0.04, 0.045, 0.04, 0.07, 0.06, 0.07, 0.06, 0.12, 0.05)


def _sample_surface(rng: np.random.Generator, joints: np.ndarray, size: float, n: int) -> np.ndarray:
    """n points on the capsules of the limbs and the head sphere of one pose (16, 3)."""
    segs = [(joints[a], joints[b], r * size) for (a, b), r in zip(_LIMBS, _RADII)]
    head_r = 0.11 * size
    areas = np.array([2 * np.pi * r * np.linalg.norm(b - a) + 4 * np.pi * r * r for a, b, r in segs] + [4 * np.pi * head_r**2])
    counts = rng.multinomial(n, areas / areas.sum())
    out = []
    for (a, b, r), c in zip(segs, counts[:-1]):
        if not c:
            continue
        t = rng.uniform(0, 1, c)
        d = rng.normal(size=(c, 3))
        axis = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        d -= (d @ axis)[:, None] * axis  # radial directions
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        out.append(a + t[:, None] * (b - a) + r * d)
    d = rng.normal(size=(counts[-1], 3))
    out.append(joints[3] + head_r * d / np.linalg.norm(d, axis=1, keepdims=True))
    return np.concatenate(out)


def make_action_sequence(seed: int, action: int, cfg: ActionConfig = ActionConfig()) -> torch.Tensor:
    """points ``(T, N, 3)`` float32 of one sequence of ``action``."""
    if not 0 <= action < len(ACTIONS):
        raise ValueError(f"action must be in [0, {len(ACTIONS)}), got {action}")
    rng = np.random.Generator(np.random.PCG64(seed))
    size = rng.uniform(*cfg.size_range)
    cover = rng.uniform(*cfg.speed_range)
    start = rng.uniform(0, 1 - cover)
    p = start + cover * np.linspace(0, 1, cfg.num_frames)
    joints = _skeleton(action, p, size)  # (T, 16, 3)
    yaw = rng.uniform(-np.pi / 3, np.pi / 3)  # viewpoint
    c, s_ = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    shift = np.array([rng.uniform(-0.5, 0.5), rng.uniform(2.0, 3.5), 0.0])
    frames = []
    for f in range(cfg.num_frames):
        pts = _sample_surface(rng, joints[f], size, cfg.num_points)
        pts = pts @ rot.T + shift + rng.normal(0, cfg.noise, pts.shape)
        frames.append(pts[rng.permutation(len(pts))])
    return torch.from_numpy((np.stack(frames) * UNITS).astype(np.float32))


class SyntheticAction(GeneratedSequences):
    """Balanced classes (``num_sequences`` a multiple of the 14 actions); item ``i`` is
    made on demand from ``(seed, split, i)``: ``{"points": (T, N, 3), "label", "sequence_id"}``."""

    def __init__(self, split: str, num_sequences: int, seed: int = 0, config: ActionConfig = ActionConfig()):
        super().__init__(split, num_sequences, seed, config)
        order = np.random.Generator(np.random.PCG64([seed, self.SPLIT_CODES[split]]))
        self.labels = torch.from_numpy(order.permutation(np.arange(num_sequences) % len(ACTIONS)))

    def check(self, num_sequences: int, config: ActionConfig) -> None:
        if num_sequences < len(ACTIONS) or num_sequences % len(ACTIONS):
            raise ValueError(f"num_sequences must be a positive multiple of {len(ACTIONS)} (balanced), got {num_sequences}")

    def make(self, index: int) -> dict[str, torch.Tensor]:
        label = int(self.labels[index])
        points = make_action_sequence(self.item_seed(index), label, self.config)
        return {"points": points, "label": torch.tensor(label)}


# ----------------------------------------------------------------------------- builder


def build_synthetic_action(cfg: "DataConfig", split: str, num_frames: int):
    """The ``synthetic_action`` dataset of a ``data`` config section (see :mod:`meteornet.data.registry`)."""
    from .synthetic_action import ActionConfig, SyntheticAction

    params = dict(cfg.params)
    seq = dataclass_params(ActionConfig, params, cfg.name)
    if num_frames > seq.num_frames:
        raise ValueError(f"clips of {num_frames} frames need sequences of at least as many; data.params.num_frames is {seq.num_frames}")
    base = SyntheticAction(split, split_size(cfg, split), cfg.data_seed, seq)
    stride = cfg.clip_stride if split == "train" else 1  # evaluation: every clip, as the protocol
    return Clips(MemoryCache(base), num_frames, stride)
