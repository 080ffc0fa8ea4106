"""Argument checks shared by the public ops. Every error names the offending argument."""

from __future__ import annotations

import numbers
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar

import numpy as np
import torch
from torch import Tensor

_TRUSTED: ContextVar[bool] = ContextVar("meteornet_trusted_inputs", default=False)


@contextmanager
def trusted_inputs() -> Iterator[None]:
    """Inside, ops skip their NaN/inf scans (one pass over every input tensor) and
    ``gather`` its index bounds (the indices come from the network's own ops). A network
    uses it after validating its own input, so that its layers do not scan the same data
    again; shapes, dtypes and parameter ranges are still checked. A no-op while
    ``torch.compile`` / ``torch.export`` trace (see :func:`checking_values`)."""
    if torch.compiler.is_compiling():
        yield
        return
    token = _TRUSTED.set(True)
    try:
        yield
    finally:
        _TRUSTED.reset(token)


def checking_values() -> bool:
    """Whether Python-level checks of tensor *values* run here (NaN scans, index bounds):
    not inside :func:`trusted_inputs`, and not while ``torch.compile`` / ``torch.export``
    trace a graph, where values are unknown. Traced graphs keep the checks that matter:
    the registered ops (``torch.ops.meteornet.*``) check their inputs' values when they run."""
    return not torch.compiler.is_compiling() and not _TRUSTED.get()


def check_float(name: str, x: object, *, shape: Sequence[int | None], finite: bool = True) -> Tensor:
    """``x`` must be a floating tensor whose shape matches ``shape`` (None = any size)."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must have a floating dtype, got {x.dtype}")
    if x.dim() != len(shape):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want} ({len(shape)} dims), got {tuple(x.shape)}")
    for axis, (got, want) in enumerate(zip(x.shape, shape)):
        if want is not None and got != want:
            raise ValueError(f"{name} must have size {want} in dim {axis}, got shape {tuple(x.shape)}")
    if finite:
        check_finite(name, x)
    return x


def check_finite(name: str, x: Tensor) -> None:
    """No NaN or inf in ``x`` (skipped where :func:`checking_values` says so)."""
    if x.numel() and x.device.type != "meta" and checking_values() and not all_finite(x):
        raise ValueError(f"{name} contains NaN or inf")


#: dtypes NumPy reads without a copy
_NUMPY_DTYPES = (torch.float16, torch.float32, torch.float64, torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8)


def _as_numpy(x: Tensor):
    """A NumPy view of a CPU tensor NumPy can read, else None."""
    if x.device.type == "cpu" and x.dtype in _NUMPY_DTYPES and x.layout == torch.strided:
        return x.detach().resolve_neg().resolve_conj().numpy()
    return None


def all_finite(x: Tensor) -> bool:
    """No NaN or inf in ``x``. On CPU by NumPy, one thread: torch's reduction runs as an
    OpenMP region above 32,768 elements, which on a machine whose cores other processes
    hold waits for descheduled threads (measured 76 ms instead of 0.09 ms for 49,152 floats
    with 6 busy processes on 2 cores; NumPy: 0.006 ms either way)."""
    a = _as_numpy(x)
    if a is not None:
        return bool(np.isfinite(a).all())
    return bool(torch.isfinite(x).all())


def min_max(x: Tensor) -> tuple[int, int]:
    """Smallest and largest value of a non-empty integer tensor (NumPy on CPU, as
    :func:`all_finite`)."""
    a = _as_numpy(x)
    if a is not None:
        return int(a.min()), int(a.max())
    return int(x.min()), int(x.max())


def check_int_tensor(name: str, x: object, *, shape: Sequence[int], low: int = 0, high: int | None = None,
                     values: bool = True) -> Tensor:
    """Integer tensor of exactly ``shape`` with values in ``[low, high]`` (the values only
    with ``values``, see :func:`check_int_values`); returned as int64."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.is_floating_point() or x.is_complex() or x.dtype == torch.bool:
        raise TypeError(f"{name} must have an integer dtype, got {x.dtype}")
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(x.shape)}")
    if values:
        check_int_values(name, x, low, high)
    return x.long()


def check_int_values(name: str, x: Tensor, low: int = 0, high: int | None = None) -> None:
    """Every value of the integer tensor ``x`` in ``[low, high]`` (not while tracing)."""
    if x.numel() and not torch.compiler.is_compiling():
        lo, hi = min_max(x)
        if lo < low:
            raise ValueError(f"{name} must be >= {low}, got a value of {lo}")
        if high is not None and hi > high:
            raise ValueError(f"{name} must be <= {high}, got a value of {hi}")


def check_lengths(name: str, lengths: object, batch: int, size: int, device: torch.device,
                  values: bool = True) -> Tensor | None:
    """Optional ``(batch,)`` valid counts in ``[0, size]`` as int64 on ``device`` (a list
    or tuple is accepted); ``values=False`` leaves the range to the op that reads them."""
    if lengths is None:
        return None
    if isinstance(lengths, (list, tuple)):
        lengths = torch.as_tensor(lengths)
    out = check_int_tensor(name, lengths, shape=(batch,), low=0, high=size, values=values)
    return out.to(device)


def check_positive_int(name: str, v: object) -> int:
    """``v`` as an int >= 1. While ``torch.export`` / ``torch.compile`` trace, a size that
    depends on an input's (a SymInt: P4DConv's ``N // spatial_stride`` anchors) is passed on
    as it is (the op's schema takes SymInt; the traced graph checks its range)."""
    if isinstance(v, torch.SymInt):
        torch._check(v >= 1, lambda: f"{name} must be >= 1")
        return v  # type: ignore[return-value]
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(v).__name__}")
    if v < 1:
        raise ValueError(f"{name} must be >= 1, got {v}")
    return int(v)


def is_scalar_radius(radius: object) -> bool:
    """One radius for every time offset (a number or 0-d tensor), not a list indexed by |dt|."""
    return not isinstance(radius, (list, tuple)) and not (isinstance(radius, Tensor) and radius.dim() == 1)


def check_radii(name: str, radius: object, *, non_decreasing: bool = False) -> list[float]:
    """A positive finite radius, or a non-empty sequence / 1-D tensor of them; with
    ``non_decreasing``, a list must not shrink with |t' - t| (the paper's Sec. 3.2)."""
    if isinstance(radius, Tensor):
        if radius.dim() > 1:
            raise ValueError(f"{name} must be a scalar or 1-D, got shape {tuple(radius.shape)}")
        values = [float(v) for v in radius.reshape(-1).tolist()]
    elif isinstance(radius, numbers.Real) and not isinstance(radius, bool):
        values = [float(radius)]
    elif isinstance(radius, Sequence) and not isinstance(radius, (str, bytes)):
        values = []
        for v in radius:
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise TypeError(f"{name} must hold real numbers, got {type(v).__name__}")
            values.append(float(v))
    else:
        raise TypeError(f"{name} must be a float or a sequence of floats, got {type(radius).__name__}")
    if not values:
        raise ValueError(f"{name} must not be empty")
    for v in values:
        if not (v > 0 and v < float("inf")):
            raise ValueError(f"{name} must be positive and finite, got {v}")
    if non_decreasing and any(b < a for a, b in zip(values, values[1:])):
        raise ValueError(f"{name} must be positive and non-decreasing in |t' - t| (paper Sec. 3.2), got {values}")
    return values


def check_same_device(**tensors: Tensor | None) -> torch.device:
    devices = {k: t.device for k, t in tensors.items() if t is not None}
    first = next(iter(devices.values()))
    for k, d in devices.items():
        if d != first:
            names = ", ".join(f"{n} on {v}" for n, v in devices.items())
            raise ValueError(f"all tensors must be on one device, got {names}")
    return first


def check_choice(name: str, value: object, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value  # type: ignore[return-value]
