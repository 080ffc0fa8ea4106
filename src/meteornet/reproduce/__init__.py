"""Reproductions of the paper's tables (``meteornet reproduce <name>``)."""
