"""Backend choice for the ops.

* ``"numba"``: the CPU kernels of :mod:`meteornet.ops._numba_kernels` (uniform grids,
  blocked exact FPS). Fastest measured on CPU at every size MeteorNet meets
  (``benchmarks/bench_ops.py``); compiled once per machine and cached on disk.
* ``"torch"``: pure PyTorch, chunked over queries so memory stays bounded. It runs on
  any device and is the CUDA path (no compile step at install). It computes exactly
  what the naive references compute.
* ``"auto"`` (default): ``"numba"`` for CPU tensors, ``"torch"`` otherwise.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ._validate import check_choice

BACKENDS = ("auto", "numba", "torch")


def resolve(backend: str, device: torch.device) -> str:
    check_choice("backend", backend, BACKENDS)
    if backend == "auto":
        return "numba" if device.type == "cpu" else "torch"
    if backend == "numba" and device.type != "cpu":
        raise ValueError(f"backend='numba' runs on CPU tensors only, got tensors on {device}")
    return backend


def kernel_dtype(dtype: torch.dtype) -> torch.dtype:
    """The precision the CPU kernels compute in: float64 stays, everything else float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def to_numpy(x: Tensor, dtype: torch.dtype | None = None) -> np.ndarray:
    """A C-contiguous NumPy view (a copy only where needed) of a CPU tensor."""
    x = x.detach()
    if dtype is not None and x.dtype != dtype:
        x = x.to(dtype)
    return x.contiguous().numpy()


def query_chunk(batch: int, n: int, width: int = 1, budget: int = 1 << 23) -> int:
    """Queries per chunk so that a dense (batch, chunk, n, width) block stays within
    ``budget`` elements (32 MiB of float32 at the default)."""
    return max(1, budget // max(1, batch * n * width))
