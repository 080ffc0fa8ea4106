"""A network's per-point output at the points it saw, carried back to every point of the frame:
segmentation labels from the nearest seen point, scene flow by inverse-distance weighting of the
3 nearest (``predict``, ``predict --stream``, tiles, ``eval --labelled``)."""

from __future__ import annotations

import numpy as np
import torch

from .. import ops


def nearest_index(points: np.ndarray, seen: torch.Tensor) -> torch.Tensor:
    """For every point of ``points (M, 3+)``, the index of the nearest of ``seen (1, n, 3)`` (on
    ``seen``'s device): how a segmentation's labels reach every point of a frame."""
    q = torch.from_numpy(np.ascontiguousarray(points[:, :3], dtype=np.float32)).unsqueeze(0).to(seen.device)
    return ops.knn(q, seen, 1).idx[0, :, 0]


def flow_at(points: np.ndarray, seen: torch.Tensor, flow: torch.Tensor) -> np.ndarray:
    """``flow (1, n, 3)`` at ``seen (1, n, 3)`` carried to every point of ``points (M, 3+)`` by
    inverse-distance weighting of the 3 nearest: float32 ``(M, 3)``."""
    q = torch.from_numpy(np.ascontiguousarray(points[:, :3], dtype=np.float32)).unsqueeze(0).to(seen.device)
    with torch.no_grad():
        return ops.idw_interpolate(q, seen, flow, k=min(3, seen.shape[1]))[0].cpu().numpy().astype(np.float32)
