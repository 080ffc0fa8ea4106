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

Scene flow of 2 or 3 frames: the items' ``ego_flow`` relates the reference frame ``T-2`` to frame
``T-1``, the backward flow of its static points to frame ``T-3``.
"""

from __future__ import annotations

import numpy as np
import torch

from .wrappers import MappedItems


def rigid_from_flow(points: np.ndarray, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R (3, 3)``, ``t (3,)`` (float64) of the rigid motion closest to moving ``points (N, 3)``
    by ``flow (N, 3)`` in least squares (:func:`meteornet.ops.rigid.rigid_fit`: Kabsch, never a
    reflection)."""
    from ...ops.rigid import rigid_fit

    a = torch.from_numpy(np.asarray(points, np.float64))
    R, t = rigid_fit(a, a + torch.from_numpy(np.asarray(flow, np.float64)))
    return R.numpy(), t.numpy()


def rigid_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The ``(4, 4)`` matrix of the motion ``x -> R x + t``."""
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, t
    return m


def apply_motion(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Points ``x (N, 3)`` moved by ``m (4, 4)``."""
    return x @ m[:3, :3].T + m[:3, 3]


def remove_ego(item: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A scene-flow item of 2 or 3 frames with every frame in the reference frame's (``T-2``)
    coordinates and ``flow`` / ``ego_flow`` the residual of the ego motion (see the module doc).
    The motion to the next frame is fitted to ``ego_flow``; with 3 frames the motion to the first
    is fitted to the backward flow of the reference frame's static points (``moving`` False).
    ``ego_motion (4, 4)``: the motion removed, reference frame -> the next; with 3 frames also
    ``ego_motion_past (4, 4)``: reference frame -> the first. The first frame's backward flow
    (into a frame the item does not hold) is zero when that frame was moved."""
    pts = item["points"]
    T = int(pts.shape[0]) if pts.ndim == 3 else 0
    need = {"ego_flow"} | ({"moving", "backward_flow"} if T == 3 else set())
    if T not in (2, 3) or not need <= set(item):
        raise ValueError("data.flow_ego: remove needs scene-flow items of 2 or 3 frames with ego_flow (and, of 3 "
                         "frames, moving and backward_flow: a generated LiDAR street, lidar_flow); got points "
                         f"{tuple(pts.shape)} and keys {sorted(item)}")
    r = T - 2
    x = [pts[f].double().numpy() for f in range(T)]
    p = x[r]
    fwd = rigid_matrix(*rigid_from_flow(p, item["ego_flow"].double().numpy()))  # reference -> next frame
    to_ref = {r: np.eye(4), T - 1: np.linalg.inv(fwd)}
    out = dict(item)
    bf = item["backward_flow"].double().numpy() if "backward_flow" in item else None
    if T == 3:
        static = ~item["moving"].numpy().astype(bool)
        past = rigid_matrix(*rigid_from_flow(p[static], bf[r][static]))  # reference -> the first frame
        to_ref[0] = np.linalg.inv(past)
        out["ego_motion_past"] = torch.from_numpy(past)
    moved = [x[f] if f == r else apply_motion(to_ref[f], x[f]) for f in range(T)]
    out["points"] = torch.from_numpy(np.stack(moved)).to(pts.dtype)
    for key in ("flow", "ego_flow"):
        out[key] = torch.from_numpy(apply_motion(to_ref[T - 1], p + item[key].double().numpy()) - p).to(item[key].dtype)
    if bf is not None:  # where each point was a revolution earlier, in the (moved) frame before it
        new = [bf[0] if r == 0 else np.zeros_like(bf[0])]
        new += [apply_motion(to_ref[f - 1], x[f] + bf[f]) - moved[f] for f in range(1, T)]
        out["backward_flow"] = torch.from_numpy(np.stack(new)).to(item["backward_flow"].dtype)
    out["ego_motion"] = torch.from_numpy(fwd)
    return out


class EgoRemoved(MappedItems):
    """The items of ``dataset`` through :func:`remove_ego` (``data.flow_ego: remove``)."""

    def __init__(self, dataset: torch.utils.data.Dataset):
        super().__init__(dataset, remove_ego)
