"""Training infrastructure. So far: atomic, resumable checkpoints."""

from .checkpoint import (
    atomic_torch_save,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)

__all__ = ["atomic_torch_save", "load_checkpoint", "rng_state", "save_checkpoint", "set_rng_state"]
