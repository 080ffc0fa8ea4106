import signal

import pytest
import torch

# The Ctrl-C tests send real SIGINTs to meteornet processes they start. A suite started as a
# background job of a non-interactive shell (`.ci/run &`, nohup) inherits SIGINT ignored, and an
# ignored signal stays ignored in every child: Python would then install no KeyboardInterrupt
# handler there and the signal would do nothing. A handler here (not SIG_IGN) is reset to the
# default in each child at exec, as in a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _share_the_cores() -> None:
    """In a test worker (pytest-xdist), torch's intra-op threads are this worker's share of the
    cores: the workers run side by side, and two workers of two threads each on two cores
    oversubscribe them (OpenMP threads that spin for a busy core: measured, the fast tier took
    195 s at two threads per worker and 107 s at one). A test that needs more threads sets them
    itself (the parallel kernels' tests do), and ``fit`` sets ``train.threads`` for its run."""
    import os

    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if os.environ.get("PYTEST_XDIST_WORKER") and workers > 1:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


_share_the_cores()

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def backends_for(device: str) -> list[str]:
    return ["numba", "torch"] if device == "cpu" else ["torch"]


# every (device, backend) pair the machine can run; CUDA cases run only where present
DEVICE_BACKENDS = [(d, b) for d in DEVICES for b in backends_for(d)]


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(1234)


def pytest_sessionstart(session):
    """With test workers (pytest-xdist, ``-n``), the Numba kernels are compiled before the workers
    start, in two processes side by side (one per dtype), so that the workers load them from
    Numba's cache instead of compiling the same kernels twice; a few seconds once they are
    cached. Without workers each kernel compiles where it is first used."""
    config = session.config
    if hasattr(config, "workerinput") or int(getattr(config.option, "numprocesses", 0) or 0) < 2:
        return
    import subprocess
    import sys

    code = ("import sys, torch; from meteornet.ops.warmup import compile_cpu_kernels; "
            "compile_cpu_kernels((getattr(torch, sys.argv[1]),))")
    procs = [subprocess.Popen([sys.executable, "-c", code, dtype], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True) for dtype in ("float32", "float64")]
    for p in procs:
        _, err = p.communicate()
        if p.returncode != 0:  # the tests then compile what they use, and fail where it matters
            sys.stderr.write(f"compiling the CPU kernels before the tests failed:\n{err[-2000:]}\n")
