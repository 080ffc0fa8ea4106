"""Command-line interface: ``meteornet <verb> ...``."""

from __future__ import annotations

import argparse
import sys


def _info(_: argparse.Namespace) -> int:
    import platform

    import numba
    import numpy
    import torch

    from . import __version__

    print(f"meteornet {__version__}")
    print(f"python {platform.python_version()}, torch {torch.__version__}, numpy {numpy.__version__}, numba {numba.__version__}")
    print(f"torch threads {torch.get_num_threads()}, numba threads {numba.config.NUMBA_NUM_THREADS}")
    print(f"CUDA available: {torch.cuda.is_available()}")
    print("ops backends: numba (CPU tensors), torch (any device; used for CUDA)")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="meteornet", description="MeteorNet for dynamic 3D point cloud sequences.")
    sub = ap.add_subparsers(dest="verb", required=True)
    b = sub.add_parser("bench", help="side-by-side benchmarks (ops: geometric ops vs peer libraries)")
    b.add_argument("target", choices=["ops"])
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see `meteornet bench ops --help`)")
    r = sub.add_parser("reproduce", help="reproduce a table of the paper (toy: grids versus point clouds)")
    r.add_argument("target", choices=["toy"])
    r.add_argument("rest", nargs=argparse.REMAINDER, help="options (see `meteornet reproduce toy --help`)")
    sub.add_parser("info", help="versions, threads and backends")
    args = ap.parse_args(argv)
    if args.verb in ("bench", "reproduce"):
        from .utils import tune_malloc

        tune_malloc()
    if args.verb == "bench":
        from . import benchmarking

        return benchmarking.main(args.rest)
    if args.verb == "reproduce":
        from .reproduce import toy

        return toy.main(args.rest)
    return _info(args)


if __name__ == "__main__":
    sys.exit(main())
