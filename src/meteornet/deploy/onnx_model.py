"""Running an exported ONNX file with the input checks PyTorch makes.

Standard ONNX has no operator that fails on a condition, so a graph fed fewer points than its
first sampling layer takes cannot refuse them: ONNX Runtime returns finite numbers where
PyTorch and the ``.pt2`` program raise ("npoint=512 exceeds the 192 points"). The export
therefore stores what the network needs in the file's metadata (frames, channels, the fewest
points per frame it runs on, measured on the PyTorch network), and :class:`OnnxModel` - an
ONNX Runtime session with those checks - refuses what PyTorch refuses, by name.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import nn

#: metadata keys written into every exported ONNX file
KEYS = ("meteornet.inputs", "meteornet.num_frames", "meteornet.in_channels", "meteornet.min_points_per_frame")


def min_points_per_frame(model: nn.Module, limit: int) -> int:
    """The fewest points per frame (1 to ``limit``) the eval-mode ``model`` runs on, found by
    bisection on random clouds: below it a sampling or neighbour layer asks for more points
    than the frames hold. ``limit`` must run."""
    from .inputs import Deployable, example_inputs

    net = Deployable(model).eval()

    def runs(n: int) -> bool:
        try:
            with torch.no_grad():
                net(**example_inputs(model, n, batch=1, seed=2))
        except ValueError:
            return False
        return True

    lo, hi = 1, int(limit)
    if runs(lo):
        return lo
    while hi - lo > 1:  # runs(hi), not runs(lo)
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if runs(mid) else (mid, hi)
    return hi


def metadata(model: nn.Module, names: list[str], limit: int) -> dict[str, str]:
    return {"meteornet.inputs": ",".join(names), "meteornet.num_frames": str(int(model.num_frames)),
            "meteornet.in_channels": str(int(getattr(model, "in_channels", 0) or 0)),
            "meteornet.min_points_per_frame": str(min_points_per_frame(model, limit))}


class OnnxModel:
    """An exported ONNX file in ONNX Runtime, called like the network:
    ``OnnxModel("seg.onnx")(points, features=None, backward_flow=None)`` with arrays or tensors
    ``(B, T, N, 3)`` / ``(B, T, N, C)``; returns the output as a NumPy array. Inputs are checked
    as PyTorch checks them (names, shapes, frames, channels, enough points per frame, finite
    values) before the session runs."""

    def __init__(self, path: str | os.PathLike, providers: list[str] | None = None):
        try:
            import onnxruntime as ort
        except ImportError:  # pragma: no cover - the deploy extra
            raise ImportError("OnnxModel needs onnxruntime: pip install 'meteornet[deploy]'") from None
        from ..utils.paths import need_file

        self.path = need_file(path, "ONNX file")
        self.session = ort.InferenceSession(str(self.path), providers=providers or ["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        missing = [k for k in KEYS if k not in meta]
        if missing:
            raise ValueError(f"{self.path} lacks meteornet's metadata ({', '.join(missing)}): export it with "
                             "`meteornet export --format onnx` of this version")
        self.inputs = meta["meteornet.inputs"].split(",")
        self.num_frames = int(meta["meteornet.num_frames"])
        self.in_channels = int(meta["meteornet.in_channels"])
        self.min_points = int(meta["meteornet.min_points_per_frame"])

    def _array(self, name: str, x, width: int) -> np.ndarray:
        a = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
        if a.ndim != 4 or a.shape[1] != self.num_frames or a.shape[3] != width:
            raise ValueError(f"{name} must be (B, {self.num_frames}, N, {width}) for {self.path.name}, got shape {a.shape}")
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"{name} must hold numbers, got dtype {a.dtype}")
        a = np.ascontiguousarray(a, dtype=np.float32)
        if not np.isfinite(a).all():
            raise ValueError(f"{name} holds NaN or inf values")
        return a

    def __call__(self, points, features=None, backward_flow=None) -> np.ndarray:
        given = {"points": points, "features": features, "backward_flow": backward_flow}
        extra = [k for k, v in given.items() if v is not None and k not in self.inputs]
        lacking = [k for k in self.inputs if given[k] is None]
        if extra or lacking:
            raise ValueError(f"{self.path.name} takes {', '.join(self.inputs)}"
                             + (f"; missing {', '.join(lacking)}" if lacking else "")
                             + (f"; it takes no {', '.join(extra)}" if extra else ""))
        feed = {k: self._array(k, given[k], self.in_channels if k == "features" else 3) for k in self.inputs}
        shape = feed["points"].shape
        for k, a in feed.items():
            if a.shape[:3] != shape[:3]:
                raise ValueError(f"{k} {a.shape} does not match points {shape} point for point")
        if shape[2] < self.min_points:
            raise ValueError(f"{self.path.name} needs at least {self.min_points} points per frame (its sampling layers "
                             f"take more points than {shape[2]} per frame hold), got points {shape}")
        return self.session.run(None, feed)[0]

    def __repr__(self) -> str:
        return (f"OnnxModel({str(self.path)!r}: inputs {', '.join(self.inputs)}, {self.num_frames} frames, "
                f">= {self.min_points} points per frame)")


def add_metadata(proto, values: dict[str, str]) -> None:
    """Write ``values`` into an ``onnx.ModelProto``'s metadata_props (replacing same keys)."""
    keep = [(p.key, p.value) for p in proto.metadata_props if p.key not in values]
    del proto.metadata_props[:]
    for k, v in [*keep, *values.items()]:
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
