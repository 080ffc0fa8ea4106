"""Write the generated datasets in the real datasets' prepared formats, so that the real
loaders (and ``meteornet data check``) run on them end to end:

* ``synthetic_action`` -> MSRAction3D prepared videos ``aXX_sYY_eZZ_sdepth.npz`` (action
  ``XX = label + 1``; train sequences get subjects 1-5, test sequences 6-10, round robin;
  ``ZZ`` numbers the takes), turned into the depth camera's axes (x right, y down, z depth:
  ``(x, y, z)_cam = (x, -z, y)`` of the generator's z-up frame) and x 300 (the MSR loader
  divides by 300 again);
* ``synthetic_flow`` with 4 frames -> MeteorNet's multi-frame KITTI ``<id>.npz`` as
  ``gen_kitti_flow.py`` writes them: ``points1..points4`` consecutive frames f0 .. f0+3 and
  ``flow`` the motion of ``points1`` towards ``points2`` (NaN where ``mask`` is False). The
  generated sequence is written in reversed time (``points1`` = its last frame, ``flow`` =
  that frame's exact backward motion), so that the KITTI loader, which reads the files newest
  last in reversed time, gives back the generated frames in their own order, the target being
  the last frame's flow towards the one before (``model.reference=last``);
  with 2 frames -> FlowNet3D's FlyingThings3D ``TRAIN_*.npz`` / ``TEST_*.npz``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...utils.atomic import atomic_savez


def export_action_to_msr(dataset, out: str | os.PathLike, split: str) -> list[Path]:
    from .msr_action import SCALE

    out = Path(out)
    base = 1 if split == "train" else 6
    written, takes = [], {}
    for i in range(len(dataset)):
        item = dataset[i]
        action = int(item["label"]) + 1
        subject = base + i % 5
        takes[(action, subject)] = takes.get((action, subject), 0) + 1
        if takes[(action, subject)] > 99:
            raise ValueError("more than 99 takes of one action and subject do not fit the MSRAction3D names")
        p = item["points"].numpy().astype(np.float64)
        pts = np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1) * SCALE  # z-up -> camera axes
        path = out / f"a{action:02d}_s{subject:02d}_e{takes[(action, subject)]:02d}_sdepth.npz"
        atomic_savez(path, points=pts.reshape(-1, 3).astype(np.float32), frame_sizes=np.full(len(pts), pts.shape[1], np.int64))
        written.append(path)
    return written


def export_flow(dataset, out: str | os.PathLike, split: str) -> list[Path]:
    out = Path(out)
    written = []
    for i in range(len(dataset)):
        item = {k: v.numpy() for k, v in dataset[i].items()}
        pts = item["points"]
        if len(pts) == 4:
            if "backward_flow" not in item:
                raise ValueError("the KITTI multi-frame export needs the sequence's backward_flow (synthetic_flow gives it)")
            flow = item["backward_flow"][3].astype(np.float64)  # frame 3's motion back to frame 2
            half = dataset.config.extent / 2
            mask = np.abs((pts[3] + flow)[:, :2]).max(1) < half  # the previous position is in view
            flow[~mask] = np.nan  # as gen_kitti_flow.py: no ground truth there
            path = out / f"{i:06d}.npz"
            atomic_savez(path, points1=pts[3], points2=pts[2], points3=pts[1], points4=pts[0], flow=flow, mask=mask)
        elif len(pts) == 2:
            path = out / f"{'TRAIN' if split == 'train' else 'TEST'}_{i:06d}.npz"
            atomic_savez(path, points1=pts[0], points2=pts[1], color1=np.zeros_like(pts[0]), color2=np.zeros_like(pts[1]),
                         flow=item["flow"], valid_mask1=item["mask"])
        else:
            raise ValueError(f"scene-flow export takes 2 frames (FlyingThings3D format) or 4 (MeteorNet KITTI), got {len(pts)}")
        written.append(path)
    return written
