"""``meteornet bench ops``: the ops timed side by side with peer libraries, on the CPU
(:mod:`meteornet.bench.cpu`) or a GPU (:mod:`meteornet.bench.gpu`); both build on
:mod:`meteornet.bench.common` (rows, the round-robin runner, the table)."""

from __future__ import annotations

import sys

import torch

from ..reproduce import options
from .common import render, run_group, write_tables
from .cpu import suite


def main(argv: list[str] | None = None) -> int:
    ap = options.parser("bench ops")
    args = ap.parse_args(argv)
    repeats = args.repeats or (5 if args.quick else 15)
    min_seconds = 0.3 if args.quick else 1.5
    device = torch.device(args.device)
    if device.type == "cuda" or args.triton_rehearsal:
        import os

        if device.type == "cuda" and not torch.cuda.is_available():
            ap.error("--device cuda: torch.cuda.is_available() is False on this machine")
        if args.triton_rehearsal and os.environ.get("TRITON_INTERPRET") != "1":
            ap.error("--triton-rehearsal needs TRITON_INTERPRET=1 in the environment (set before Python starts)")
        from .gpu import run

        out = run(device, 1 if args.triton_rehearsal else repeats, tiny=args.triton_rehearsal)  # a rehearsal: one timed call
        write_tables(args.markdown, out)
        return 0
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; medians of >= {repeats} round-robin calls", flush=True)
    out = []
    for title, rows in suite(quick=args.quick):
        run_group(rows, repeats, min_seconds)
        table = render(title, rows)
        print(table + "\n", flush=True)
        out.append(table)
    write_tables(args.markdown, out)
    return 0




if __name__ == "__main__":
    sys.exit(main())
