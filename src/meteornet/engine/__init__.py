"""Training infrastructure: ``fit`` (train a configuration, resumable), ``evaluate``,
``build_model`` (a configuration's network), ``load_run`` (a checkpoint's network, task and
configuration in one call), atomic resumable checkpoints."""

from .checkpoint import (
    atomic_torch_save,
    load_checkpoint,
    load_weights,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from .run import Run, load_run
from .build import build_model
from .evaluate import evaluate
from .trainer import fit

__all__ = ["Run", "atomic_torch_save", "build_model", "evaluate", "fit", "load_checkpoint", "load_run", "load_weights",
           "rng_state", "save_checkpoint", "set_rng_state"]
