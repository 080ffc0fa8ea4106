"""meteornet: MeteorNet (Liu, Yan, Bohg, ICCV 2019) for dynamic 3D point cloud sequences.

Tensor layout, everywhere in the package: channels-last.

* one cloud batch: points ``(B, N, 3)``, features ``(B, N, C)``, ``lengths (B,)``;
* a sequence batch: points ``(B, T, N, 3)``, features ``(B, T, N, C)``, ``lengths (B, T)``;
* modules that mix frames flatten a sequence to ``(B, T * N, ...)`` with a per-point
  integer frame index ``(B, T * N)``.

Layers: :mod:`meteornet.ops` (pure functions on tensors).

Importing the package registers its ops with PyTorch (``torch.ops.meteornet.*``), so that a
``torch.export`` program saved by :mod:`meteornet.deploy` loads with plain
``torch.export.load(path)`` after ``import meteornet``.
"""

__version__ = "0.1.0"

from . import ops as _ops  # noqa: E402,F401 - registers torch.ops.meteornet.*
