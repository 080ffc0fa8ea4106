"""Point subsets of the real datasets' frames: a reproducible generator per (sample, frame,
epoch) and resampling to a fixed number of points, as the original loaders do."""

from __future__ import annotations

import numpy as np


def point_rng(seed: int, sample: int, frame: int, epoch: int | None = None) -> np.random.Generator:
    """The draw of one frame's point subset: a function of (seed, sample, frame), and of the
    epoch for the training split's fresh subset per epoch (``epoch=None``: the fixed subset
    that evaluation uses, the same on every read)."""
    key = [seed, sample, frame] if epoch is None else [seed, sample, frame, epoch, 0xE9]
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(key)))


def resample_indices(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k indices into n points: without replacement when n >= k, else every point
    repeated as many whole times as fit plus a random remainder (the original loader)."""
    if n == 0:
        raise ValueError("cannot sample points from an empty frame")
    if n >= k:
        return rng.choice(n, k, replace=False)
    reps = np.tile(np.arange(n), k // n)
    return np.concatenate([reps, rng.choice(n, k - len(reps), replace=False)])


def resample(n_in: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` indices into ``n_in`` points: sorted, without replacement when there are enough;
    else every point once and a random remainder (as ``meteornet predict`` and ``Stream`` resample a
    frame a user brings)."""
    if n_in >= n:
        return np.sort(rng.choice(n_in, n, replace=False))
    extra = rng.choice(n_in, n - n_in, replace=True)
    return np.concatenate([np.arange(n_in), extra])
