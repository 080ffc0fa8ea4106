"""Modules built on :mod:`meteornet.ops` (channels-last, see the package docstring)."""

from .mlp import SharedMLP, masked_max
from .propagation import FeaturePropagation, FlowEmbedding, SetUpConv
from .sequence import FlatSequence, flatten_frames, unflatten_frames
from .set_abstraction import MeteorModule, SampledSet, SetAbstraction

__all__ = [
    "FeaturePropagation",
    "FlatSequence",
    "FlowEmbedding",
    "MeteorModule",
    "SampledSet",
    "SetAbstraction",
    "SetUpConv",
    "SharedMLP",
    "flatten_frames",
    "masked_max",
    "unflatten_frames",
]
