"""Compile the CPU kernels ahead of their first use.

The Numba kernels compile on first use, once per machine, and are cached on disk
(``__pycache__`` beside the package, or ``NUMBA_CACHE_DIR``): a fresh install pays about a
minute of compilation on 2 cores, spread over the first calls of each op. A container image
build, a test session or a service that should answer its first request at full speed pays it
up front instead::

    python -c "from meteornet.ops.warmup import compile_cpu_kernels; compile_cpu_kernels()"

Each dtype compiles independently of the other: two processes, one dtype each, compile them
side by side (``tests/conftest.py`` does so before the test workers start).
"""

from __future__ import annotations

import torch

from . import _backend

#: the dtypes the CPU kernels run in (every other dtype computes in float32: ``_backend.kernel_dtype``)
KERNEL_DTYPES = (torch.float32, torch.float64)


def compile_cpu_kernels(dtypes: tuple[torch.dtype, ...] = KERNEL_DTYPES) -> None:
    """Compile (or load from the cache) every CPU kernel of the ops for ``dtypes``: farthest point
    sampling of one cloud and of a batch, the ball query and kNN, each in its parallel and its
    serial form. A no-op apart from that: the calls run on a few thousand random points."""
    from .neighbors import ball_query, knn
    from .sampling import farthest_point_sample

    threads = torch.get_num_threads()
    W = _backend.MIN_PARALLEL_WORK
    n = 1 << 12
    try:
        for dtype in dtypes:
            g = torch.Generator().manual_seed(0)
            cloud = torch.rand(1, n, 3, generator=g, dtype=dtype)
            for t in (max(2, threads), 1):  # the parallel twins run with two threads or more
                torch.set_num_threads(t)
                farthest_point_sample(cloud[:, :500], 10)  # one cloud
                farthest_point_sample(torch.rand(2, n, 3, generator=g, dtype=dtype), W["fps"] // (2 * n) + 1)
                ball_query(torch.rand(1, W["ball"] // 8 + 1, 3, generator=g, dtype=dtype), cloud, 0.05, 8)
                knn(torch.rand(1, W["knn"] // 3 + 1, 3, generator=g, dtype=dtype), cloud, 3)
    finally:
        torch.set_num_threads(threads)
