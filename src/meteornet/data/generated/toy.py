"""The paper's toy particle dataset (Sec. 4, "Grids versus point clouds").

A particle moves inside a 100 x 100 x 100 cube along one of the 6 axis directions
(+-x, +-y, +-z) for 4 frames. Four speed classes: 0 "static" (no motion), 1 "slow"
(step U[0.09, 0.11]), 2 "medium" (U[0.9, 1.1]), 3 "fast" (U[9, 11]). Each of the three
steps draws its own length from the class's range. The start is drawn uniformly among the
positions from which the whole trajectory stays inside the cube (so no point ever leaves
it). Classes are balanced exactly (2000 training and 200 validation sequences: 500 and 50
per class); directions are uniform. Everything is generated from a seed with NumPy's
PCG64, so a seed always gives the same data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

CUBE = 100.0
NUM_FRAMES = 4
CLASSES = ("static", "slow", "medium", "fast")
STEP_RANGES = ((0.0, 0.0), (0.09, 0.11), (0.9, 1.1), (9.0, 11.0))
DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)


@dataclass(frozen=True)
class ToyParticles:
    """points ``(S, T=4, N=1, 3)`` float32 in [0, 100]; labels ``(S,)`` int64 speed class;
    directions ``(S,)`` int64 index into :data:`DIRECTIONS`; steps ``(S, 3)`` step lengths."""

    points: torch.Tensor
    labels: torch.Tensor
    directions: torch.Tensor
    steps: torch.Tensor

    def __len__(self) -> int:
        return len(self.labels)


def make_toy_particles(num: int, seed: int) -> ToyParticles:
    """``num`` sequences (a multiple of 4: exact class balance), shuffled, from ``seed``."""
    if num < 4 or num % 4:
        raise ValueError(f"num must be a positive multiple of 4 (balanced classes), got {num}")
    rng = np.random.Generator(np.random.PCG64(seed))
    labels = rng.permutation(np.repeat(np.arange(4), num // 4))
    directions = rng.integers(0, 6, size=num)
    lo = np.array([r[0] for r in STEP_RANGES])[labels]
    hi = np.array([r[1] for r in STEP_RANGES])[labels]
    steps = lo[:, None] + (hi - lo)[:, None] * rng.random((num, NUM_FRAMES - 1))
    travel = np.concatenate([np.zeros((num, 1)), np.cumsum(steps, axis=1)], axis=1)  # (S, T) distance from start
    d = DIRECTIONS[directions]  # (S, 3)
    total = travel[:, -1]
    # start uniform over the positions that keep the trajectory inside [0, CUBE]
    low = np.where(d < 0, total[:, None], 0.0)
    high = np.where(d > 0, CUBE - total[:, None], CUBE)
    start = low + (high - low) * rng.random((num, 3))
    pts = start[:, None, :] + travel[:, :, None] * d[:, None, :]  # (S, T, 3)
    return ToyParticles(
        points=torch.from_numpy(pts[:, :, None, :].astype(np.float32)),
        labels=torch.from_numpy(labels.astype(np.int64)),
        directions=torch.from_numpy(directions.astype(np.int64)),
        steps=torch.from_numpy(steps),
    )


def toy_splits(seed: int, num_train: int = 2000, num_val: int = 200) -> tuple[ToyParticles, ToyParticles]:
    """The paper's splits: independent streams for training and validation."""
    seeds = np.random.SeedSequence(seed).spawn(2)
    return (
        make_toy_particles(num_train, int(seeds[0].generate_state(1)[0])),
        make_toy_particles(num_val, int(seeds[1].generate_state(1)[0])),
    )
