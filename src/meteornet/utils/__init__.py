"""Small runtime helpers."""

from .runtime import tune_malloc

__all__ = ["tune_malloc"]
