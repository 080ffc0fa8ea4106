"""Geometric ops of MeteorNet: sampling, neighbour search, interpolation, flow chaining.

Plain functions on channels-last tensors: points ``(B, N, 3)``, features ``(B, N, C)``,
optional ``lengths (B,)`` for clouds of unequal size (the rest of each row is padding).
Each op has a pure-PyTorch ``*_naive`` reference with the same signature, used by the
tests and as documentation of the exact semantics. The fast implementation is chosen
by device (see :mod:`meteornet.ops._backend`): own Numba kernels on CPU, chunked
PyTorch on other devices. Indices are never differentiable; distances and
interpolated values are, with respect to coordinates and values.
"""

from .gather import gather
from .interpolate import (
    chain_flow,
    chain_flow_at,
    chain_flow_naive,
    idw_interpolate,
    idw_interpolate_naive,
)
from .neighbors import (
    KNN,
    Neighbors,
    ball_query,
    ball_query_naive,
    knn,
    knn_naive,
    spatiotemporal_ball_query,
    spatiotemporal_ball_query_naive,
)
from .sampling import farthest_point_sample, farthest_point_sample_naive

__all__ = [
    "KNN",
    "Neighbors",
    "ball_query",
    "ball_query_naive",
    "chain_flow",
    "chain_flow_at",
    "chain_flow_naive",
    "farthest_point_sample",
    "farthest_point_sample_naive",
    "gather",
    "idw_interpolate",
    "idw_interpolate_naive",
    "knn",
    "knn_naive",
    "spatiotemporal_ball_query",
    "spatiotemporal_ball_query_naive",
]
