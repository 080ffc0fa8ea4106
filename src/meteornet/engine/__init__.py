"""Training infrastructure: ``fit`` (train a configuration, resumable), ``evaluate``,
``build_model`` (a configuration's network), atomic resumable checkpoints."""

from .checkpoint import (
    atomic_torch_save,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)

from .trainer import build_model, evaluate, fit  # noqa: E402

__all__ = ["atomic_torch_save", "build_model", "evaluate", "fit", "load_checkpoint", "rng_state", "save_checkpoint",
           "set_rng_state"]
