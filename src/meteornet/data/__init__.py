"""Datasets. Embedded and generated: :mod:`meteornet.data.toy` (the paper's particle set)."""

from .toy import ToyParticles, make_toy_particles, toy_splits

__all__ = ["ToyParticles", "make_toy_particles", "toy_splits"]
