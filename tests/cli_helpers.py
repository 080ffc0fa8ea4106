"""``meteornet ARGS`` run in the test process: ``main()`` as the console script calls it, with
its exit status, stdout and stderr returned as ``subprocess.run`` returns them. Faster than a
new process by the seconds of importing torch; what only a real process shows (Python's own
handling of an exception that escapes ``main``, signals) stays with the tests that start one."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    from meteornet.cli import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(argv)
            except SystemExit as stop:  # argparse: --help / --version (0), a usage error (2)
                rc = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess(["meteornet", *argv], rc, out.getvalue(), err.getvalue())
