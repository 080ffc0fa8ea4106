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

import sys as _sys


def _started_as_the_command() -> bool:
    """Whether this import starts the ``meteornet`` command (its console script, or ``python -m
    meteornet``): the command registers the ops itself once its arguments are read, so that
    ``meteornet --help`` and ``--version`` answer without importing torch."""
    main = _sys.modules.get("__main__")
    script = (getattr(main, "__file__", None) or "").replace("\\", "/").rsplit("/", 1)[-1]
    if script in ("meteornet", "meteornet-script.py"):
        return True
    argv = getattr(_sys, "orig_argv", [])  # the interpreter's own options come before -m
    i = 1
    while i < len(argv) - 1:
        if argv[i] == "-m":
            return argv[i + 1] == "meteornet"
        if argv[i] in ("-X", "-W", "--check-hash-based-pycs"):  # an option with a value of its own
            i += 1
        elif argv[i] == "-c" or not argv[i].startswith("-"):
            break
        i += 1
    return False


if not _started_as_the_command():
    from . import ops as _ops  # noqa: E402,F401 - registers torch.ops.meteornet.*
