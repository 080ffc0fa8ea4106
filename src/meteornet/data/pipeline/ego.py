"""Scene flow with the ego motion removed (``data.flow_ego: remove``).

A LiDAR on a car sees the whole static world move by the car's motion. That motion is one rigid
transform, and point-to-point ICP on two whole sweeps measures it to centimetres, while a network
that sees a few hundred points of each sweep has to guess it (and on a real recording guesses its
training streets' mean speed). With ``data.flow_ego: remove`` the network never sees it:

* in training (:class:`EgoRemoved`), the item's second frame is moved into the reference frame's
  coordinates by the rigid motion of its static world (fitted, Kabsch, to the item's ``ego_flow``:
  where every reference point would go if nothing moved), and the flow the network learns is what
  is left: the objects' own motion (and the rolling shutter's residue, a few centimetres);
* in ``predict`` and ``eval`` (:mod:`meteornet.engine.ego`), ICP measures that motion on the two
  scans, the second is moved by its inverse before the network runs, and the network's flow is
  carried back through the motion: ``flow = R (p + f) + t - p``.

Two-frame scene flow only (the items' ``ego_flow`` relates frame ``T-2`` to frame ``T-1`` only).
"""

from __future__ import annotations

import numpy as np
import torch

from .wrappers import MappedItems


def rigid_from_flow(points: np.ndarray, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R (3, 3)``, ``t (3,)`` (float64) of the rigid motion closest to moving ``points (N, 3)``
    by ``flow (N, 3)`` in least squares (Kabsch; never a reflection)."""
    a = np.asarray(points, np.float64)
    b = a + np.asarray(flow, np.float64)
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return R, cb - R @ ca


def remove_ego(item: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A two-frame scene-flow item with its second frame in the first frame's coordinates and
    ``flow`` / ``ego_flow`` the residual of the ego motion (see the module doc); ``ego_motion
    (4, 4)`` the motion removed (first frame's coordinates -> second's)."""
    pts = item["points"]
    if pts.ndim != 3 or pts.shape[0] != 2 or "ego_flow" not in item:
        raise ValueError("data.flow_ego: remove needs two-frame scene-flow items with ego_flow "
                         f"(a generated LiDAR street, lidar_flow); got points {tuple(pts.shape)} and keys {sorted(item)}")
    p = pts[0].double().numpy()
    R, t = rigid_from_flow(p, item["ego_flow"].double().numpy())
    inv = lambda x: (x - t) @ R  # noqa: E731 - R^T (x - t), row vectors
    out = dict(item)
    q = inv(pts[1].double().numpy())
    out["points"] = torch.from_numpy(np.stack([p, q])).to(pts.dtype)
    for key in ("flow", "ego_flow"):
        out[key] = torch.from_numpy(inv(p + item[key].double().numpy()) - p).to(item[key].dtype)
    if "backward_flow" in item:  # frame 1's points moved; where they were a revolution earlier did not
        bf = item["backward_flow"].double().numpy()
        prev = pts[1].double().numpy() + bf[1]
        out["backward_flow"] = torch.from_numpy(np.stack([bf[0], prev - q])).to(item["backward_flow"].dtype)
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, t
    out["ego_motion"] = torch.from_numpy(m)
    return out


class EgoRemoved(MappedItems):
    """The items of ``dataset`` through :func:`remove_ego` (``data.flow_ego: remove``)."""

    def __init__(self, dataset: torch.utils.data.Dataset):
        super().__init__(dataset, remove_ego)
