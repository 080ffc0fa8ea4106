"""Time every op and backend against peer libraries, side by side in one run.

    python benchmarks/bench_ops.py [--quick] [--markdown FILE]

Same as ``meteornet bench ops``; see :mod:`meteornet.bench` for what is measured.
"""

import sys

from meteornet.bench import main

if __name__ == "__main__":
    sys.exit(main())
