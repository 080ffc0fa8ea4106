"""Statistics of a scene-flow dataset as a FlowNet3D-style network samples it, and the rule
that sizes the network's radii from them.

For the reference frame of every scene (the points whose flow is estimated), the levels of
the network are taken as it takes them, by farthest point sampling (``npoints``, e.g.
FlowNet3D's 1024 / 256 / 64 / 16 of 2048). Per level ``l``:

* ``spacing``: median distance from a level-``l`` point to its nearest other level-``l`` point;
* ``ball``: median distance from a level-``l`` point to its ``k``-th nearest point of level
  ``l - 1`` (``k = nsample / 2``, the SA layer's half-full ball; the *radius rule*);
* ``per_object``: median number of level-``l`` points on a moving object (objects with at
  least one input point), when the data carries ``object_id``.

And per dataset: ``motion`` the mean flow norm (the zero-flow EPE), ``motion / spacing_2``
(how far things move in units of the level where the frames meet), ``static`` the share of
points whose flow is under 1 cm.

**Radius rule.** SA layer ``l`` gets ``r_l = ball_l`` rounded to two significant digits: the
median centre then finds half its ``nsample`` neighbours within the radius, as PointNet++'s
radii do on the data they were chosen for. Up-convolutions take the ``nsample`` nearest
(kNN, as the original), so they need no radius.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from ... import ops


@dataclass
class FlowStatistics:
    npoints: list[int]
    spacing: list[float]  # per level 1..L
    ball: list[float]  # per level 1..L: the radius rule's value
    per_object: list[float] = field(default_factory=list)  # per level 0..L (empty without object ids)
    motion: float = 0.0
    static: float = 0.0
    scenes: int = 0

    @property
    def motion_per_spacing2(self) -> float:
        return self.motion / self.spacing[1] if len(self.spacing) > 1 else float("nan")

    def radii(self) -> list[float]:
        return [round_sig(r) for r in self.ball]

    def rows(self) -> list[tuple[str, str]]:
        out = [("points per level", " / ".join(str(n) for n in self.npoints)),
               ("spacing per level (m)", " / ".join(f"{s:.2f}" for s in self.spacing)),
               ("radius rule per level (m)", " / ".join(f"{r:.2f}" for r in self.ball))]
        if self.per_object:
            out.append(("points per moving object, level 0..L", " / ".join(f"{p:.0f}" for p in self.per_object)))
        out += [("mean flow norm (m)", f"{self.motion:.3f}"),
                ("motion / level-2 spacing", f"{self.motion_per_spacing2:.2f}"),
                ("static share (|flow| < 1 cm)", f"{100 * self.static:.1f} %")]
        return out


def round_sig(x: float, digits: int = 2) -> float:
    if x <= 0:
        return float(x)
    return float(f"{x:.{digits}g}")


def flow_statistics(dataset, npoints: Sequence[int], nsample: Sequence[int] = (16, 16, 8, 8),
                    num_scenes: int = 16, ref: int | None = None) -> FlowStatistics:
    """Statistics of the first ``num_scenes`` items of a scene-flow dataset (items with
    ``points (T, N, 3)``, ``flow (N, 3)``, ``mask (N,)`` and optionally ``object_id``);
    ``ref`` is the reference frame (default ``T - 2``)."""
    if len(nsample) != len(npoints):
        raise ValueError(f"nsample needs one entry per level, got {len(nsample)} for {len(npoints)} levels")
    n = min(num_scenes, len(dataset))
    if n == 0:
        raise ValueError("the dataset holds no scenes")
    L = len(npoints)
    spacing: list[list[float]] = [[] for _ in range(L)]
    ball: list[list[float]] = [[] for _ in range(L)]
    per_obj: list[list[int]] = [[] for _ in range(L + 1)]
    norms, static = [], []
    for i in range(n):
        item = dataset[i]
        pts = item["points"]
        r = pts.shape[0] - 2 if ref is None else ref
        x = pts[r].double().unsqueeze(0)  # (1, N, 3)
        flow = item["flow"].double()
        m = item["mask"].bool()
        nrm = flow.norm(dim=-1)
        norms.append(nrm[m])
        static.append((nrm < 0.01)[m])
        oid = item.get("object_id")
        oid = None if oid is None else oid[r]
        moving = None
        if oid is not None:
            moving = [int(k) for k in torch.unique(oid) if k >= 0 and float(nrm[oid == k].max()) >= 0.01]
            for k in moving:
                per_obj[0].append(int((oid == k).sum()))
        prev, prev_idx = x, torch.arange(x.shape[1]).unsqueeze(0)
        for lv, (npt, ns) in enumerate(zip(npoints, nsample)):
            npt = min(int(npt), prev.shape[1])
            sel = ops.farthest_point_sample(prev, npt)
            cur = ops.gather(prev, sel)
            cur_idx = torch.gather(prev_idx, 1, sel)
            if npt > 1:
                spacing[lv].append(float(ops.knn(cur, cur, 2).dists2[..., 1].sqrt().median()))
            k = max(1, min(int(ns) // 2, prev.shape[1]))
            ball[lv].append(float(ops.knn(cur, prev, k).dists2[..., k - 1].sqrt().median()))
            if moving is not None:
                lab = oid[cur_idx[0]]
                for obj in moving:
                    per_obj[lv + 1].append(int((lab == obj).sum()))
            prev, prev_idx = cur, cur_idx
    norms_t, static_t = torch.cat(norms), torch.cat(static)
    return FlowStatistics(
        npoints=[int(p) for p in npoints],
        spacing=[float(np.median(s)) if s else float("nan") for s in spacing],
        ball=[float(np.median(b)) for b in ball],
        per_object=[float(np.median(p)) for p in per_obj] if per_obj[0] else [],
        motion=float(norms_t.mean()) if norms_t.numel() else 0.0,
        static=float(static_t.double().mean()) if static_t.numel() else 0.0,
        scenes=n,
    )
