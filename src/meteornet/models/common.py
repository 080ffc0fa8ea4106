"""Input checks and heads shared by the networks."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ..nn import SampledSet, SetAbstraction
from ..ops._validate import check_float, check_radii


def param_dtype(module: nn.Module) -> torch.dtype | None:
    """The dtype of a module's (first) parameter, or None."""
    p = next(module.parameters(), None)
    return None if p is None else p.dtype


def check_sequence(
    name: str, points: Tensor, features: Tensor | None, in_channels: int, num_frames: int | None,
    dtype: torch.dtype | None = None,
) -> tuple[int, int, int]:
    """points ``(B, T, N, 3)``; features ``(B, T, N, in_channels)`` or None, of the model's
    parameter ``dtype`` when given. Returns B, T, N."""
    if not hasattr(points, "dim") or points.dim() != 4:
        shape = tuple(points.shape) if hasattr(points, "shape") else type(points).__name__
        raise ValueError(f"{name} takes points of shape (B, T, N, 3), got {shape}")
    check_float("points", points, shape=(None, None, None, 3))
    B, T, N, _ = points.shape
    if dtype is not None and points.dtype != dtype and not torch.is_autocast_enabled(points.device.type):
        raise TypeError(f"{name}: points are {points.dtype} but the model's parameters are {dtype}; "
                        f"convert one (points.to({dtype}) or model.to({points.dtype}))")
    if B == 0:
        raise ValueError(f"{name}: points holds no sequence (batch size B=0); pass at least one")
    if num_frames is not None and T != num_frames:
        raise ValueError(f"{name} was built for {num_frames} frame(s), got points with T={T}")
    if N == 0:
        raise ValueError(f"{name}: frames hold no points (N=0)")
    got = 0 if features is None else features.shape[-1]
    if got != in_channels:
        raise ValueError(f"{name} was built for {in_channels} feature channels, got {got}")
    if features is not None:
        if features.dim() != 4 or tuple(features.shape[:3]) != (B, T, N):
            raise ValueError(f"features must have shape ({B}, {T}, {N}, {in_channels}), got {tuple(features.shape)}")
        check_float("features", features, shape=(B, T, N, in_channels))
        if features.dtype != points.dtype:
            raise TypeError(f"{name}: features are {features.dtype} but points are {points.dtype}")
    return B, T, N


def refuse_lengths(name: str, lengths: Tensor | None) -> None:
    """The networks whose tube convolutions sample ``N // spatial_stride`` anchors per frame take
    frames of one size: ``lengths`` (ragged frames) is refused by name."""
    if lengths is not None:
        raise ValueError(f"{name} takes frames of equal size (lengths=None): resample each frame to N points, as "
                         "its released loader does")


def radius_list(radius: Sequence[float], num_frames: int, name: str = "radius") -> list[float]:
    """A radius per |dt| < num_frames, from a list that must cover them all."""
    radii = check_radii(name, list(radius), non_decreasing=True)
    if len(radii) < num_frames:
        raise ValueError(
            f"{name} has {len(radii)} entries but {num_frames} frames need one per time offset 0..{num_frames - 1}"
        )
    return radii[:num_frames]


class ClassifierHead(nn.Module):
    """``FC(512) -> BN -> ReLU -> Dropout -> FC(num_classes)`` (PointNet++ / MeteorNet-cls).
    ``bias``: a bias before the BatchNorm too, ``eps``: its epsilon (the released code: True, 1e-3)."""

    def __init__(self, in_channels: int, num_classes: int, hidden: int = 512, dropout: float = 0.5, *,
                 bias: bool = False, eps: float = 1e-5) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_channels, hidden, bias=bias),
            nn.BatchNorm1d(hidden, eps=eps),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(hidden, num_classes),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class SetAbstractionStack(nn.Module):
    """PointNet++ encoder: set-abstraction layers applied in turn to one frame.
    ``forward(xyz (B, N, 3), features, lengths (B,) or (B, 1))`` -> every level's
    :class:`~meteornet.nn.SampledSet`."""

    def __init__(self, in_channels: int, npoints: Sequence[int], nsample: int, radius: Sequence[float],
                 mlps: Sequence[Sequence[int]], mode: str, fps_start: str) -> None:
        super().__init__()
        layers, c = [], in_channels
        for npoint, r, mlp in zip(npoints, radius, mlps):
            layers.append(SetAbstraction(npoint, r, nsample, c, mlp, mode=mode, fps_start=fps_start))
            c = layers[-1].out_channels
        self.layers = nn.ModuleList(layers)
        self.out_channels = [m.out_channels for m in layers]

    def forward(self, xyz: Tensor, features: Tensor | None, lengths: Tensor | None = None) -> list[SampledSet]:
        n = None if lengths is None else torch.as_tensor(lengths).reshape(-1)
        levels = []
        for layer in self.layers:
            out = layer(xyz, features, lengths=n)
            levels.append(out)
            xyz, features, n = out.xyz, out.features, None
        return levels


#: what ``fidelity`` may be: the package's network, or exactly the authors' released one
FIDELITIES = ("package", "original")
#: the released TensorFlow code's BatchNorm epsilon (``tf.contrib.layers.batch_norm``'s default)
RELEASED_BN_EPS = 1e-3


def resolve_rules(name: str, fidelity: str, given: dict, package: dict, original: dict) -> dict:
    """The options of ``given`` left at None take the value of the chosen ``fidelity``
    (``package`` or ``original``: the released code's); an option given that the released
    network does not have is refused under ``fidelity="original"``."""
    if fidelity not in FIDELITIES:
        raise ValueError(f"{name}: fidelity must be 'package' or 'original', got {fidelity!r}")
    rules = original if fidelity == "original" else package
    out = {}
    for key, value in given.items():
        if value is None:
            out[key] = rules[key]
        elif fidelity == "original" and value != rules[key]:
            raise ValueError(f"{name}: fidelity='original' builds the released network, whose {key} is {rules[key]!r}; "
                             f"leave {key} unset, or choose {key}={value!r} with fidelity='package'")
        else:
            out[key] = value
    return out


def time_channel(time: Tensor, dtype: torch.dtype) -> Tensor:
    """A frame index ``(B, N)`` as a feature channel ``(B, N, 1)`` of ``dtype``."""
    return time.to(dtype).unsqueeze(-1)


def released_tensors(state: dict) -> dict[str, Tensor]:
    """A state dict saved by a released PyTorch training, DataParallel's ``module.`` taken off and
    the 1x1 convolutions' ``(out, in, 1[, 1])`` weights as linear ``(out, in)`` weights."""
    out = {}
    for key, value in state.items():
        key = key[len("module."):] if key.startswith("module.") else key
        out[key] = value.reshape(value.shape[:2]) if key.endswith("weight") and value.dim() > 2 else value
    return out


def load_mapped_state_dict(model: nn.Module, mapped: dict[str, Tensor], what: str) -> None:
    """Load ``mapped`` (a released state dict already renamed to ``model``'s keys) into ``model``:
    every key must be used and every entry filled, or it raises naming them (``what``: the network)."""
    own = model.state_dict()
    unknown, missing = sorted(set(mapped) - set(own)), sorted(set(own) - set(mapped))
    if unknown or missing:
        raise KeyError(f"the state dict does not fit this {what}: unknown {unknown[:6]}, missing {missing[:6]}")
    model.load_state_dict(mapped)
