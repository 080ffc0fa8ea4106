"""The common frame of the generated datasets: splits, sizes, per-item seeds."""

from __future__ import annotations

import hashlib
import importlib
import inspect
from dataclasses import asdict
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch


class GeneratedSequences(torch.utils.data.Dataset):
    """``split`` in {"train", "val", "test"}; item ``i`` is made on demand by
    :meth:`make` from the seed :meth:`item_seed` derives from ``(seed, split, i)``, so any
    item can be made in any order by any worker; every item carries its ``sequence_id``."""

    SPLIT_CODES: ClassVar[dict[str, int]] = {"train": 0, "val": 1, "test": 2}

    def __init__(self, split: str, num_sequences: int, seed: int, config: Any):
        if split not in self.SPLIT_CODES:
            raise ValueError(f"split must be one of {', '.join(self.SPLIT_CODES)}, got {split!r}")
        self.check(num_sequences, config)
        self.split, self.num_sequences, self.seed, self.config = split, num_sequences, seed, config

    def check(self, num_sequences: int, config: Any) -> None:
        """Refuse sizes and options this generator cannot make (subclasses add theirs)."""
        if num_sequences < 1:
            raise ValueError(f"num_sequences must be >= 1, got {num_sequences}")

    def make(self, index: int) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def __len__(self) -> int:
        return self.num_sequences

    def item_seed(self, index: int) -> int:
        ss = np.random.SeedSequence([self.seed, self.SPLIT_CODES[self.split], index])
        return int(ss.generate_state(1, dtype=np.uint64)[0])

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < self.num_sequences:
            raise IndexError(f"index {index} out of range for {self.num_sequences} sequences")
        item = self.make(index)
        item["sequence_id"] = torch.tensor(index)
        return item

    #: modules besides the class's own whose code shapes the items (their files join the fingerprint)
    generator_modules: ClassVar[tuple[str, ...]] = ()

    def generator_files(self) -> list[Path]:
        """The source files whose code makes the items: the class's module and ``generator_modules``."""
        return [Path(inspect.getfile(type(self))), *(Path(inspect.getfile(importlib.import_module(m)))
                                                      for m in self.generator_modules)]

    def describe(self) -> dict:
        """What the items depend on: split, size, seed, options and a fingerprint of the
        generator's code (so a disk cache made by another version is never read back)."""
        digest = hashlib.sha1()
        for f in sorted(self.generator_files()):
            digest.update(f.read_bytes())
        return {"split": self.split, "num_sequences": self.num_sequences, "seed": self.seed, **asdict(self.config),
                "generator": digest.hexdigest()[:12]}
