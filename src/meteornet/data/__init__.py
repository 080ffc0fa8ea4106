"""Datasets, embedded and generated from a seed (no download):

* :mod:`meteornet.data.toy`: the paper's particle set (Sec. 4);
* :mod:`meteornet.data.synthetic_flow`: rigid objects over a ground plane, scene flow;
* :mod:`meteornet.data.synthetic_action`: an articulated figure performing 14 actions.
"""

from .synthetic_action import (
    ACTIONS,
    ActionConfig,
    SyntheticAction,
    make_action_sequence,
)
from .synthetic_flow import FlowSceneConfig, SyntheticFlow, make_flow_sequence
from .toy import ToyParticles, make_toy_particles, toy_splits

__all__ = ["ACTIONS", "ActionConfig", "FlowSceneConfig", "SyntheticAction", "SyntheticFlow", "ToyParticles", "make_action_sequence", "make_flow_sequence", "make_toy_particles", "toy_splits"]
