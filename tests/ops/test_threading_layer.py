"""Every value of ``NUMBA_THREADING_LAYER`` Numba accepts works with the ops, or is refused with
one line. Numba fixes its layer once per process, so each case runs in a subprocess."""

import os
import subprocess
import sys

import pytest
import torch

from meteornet.ops._backend import NUMBA_LAYERS, load_tbb

# a parallel kernel (16,384 points, 2,048 queries: above MIN_PARALLEL_WORK) on two threads,
# compared with the same call on one thread (the serial twin): equal indices and counts
RUN = r"""
import sys, torch, numba
from meteornet import ops
%s
torch.manual_seed(0)
p = torch.rand(1, 16384, 3)
torch.set_num_threads(2)
a = ops.ball_query(p[:, :2048], p, 0.05, 32)
layer = numba.threading_layer()
torch.set_num_threads(1)
b = ops.ball_query(p[:, :2048], p, 0.05, 32)
assert torch.equal(a.idx, b.idx) and torch.equal(a.count, b.count)
print("LAYER", layer)
print("DYNAMO", "torch._dynamo" in sys.modules)
%s
"""

#: `meteornet info` in the same process, after the kernel ran (or before it, where it is refused)
INFO = "from meteornet.cli import main; main(['info'])"


def _run(value: str | None, prelude: str = "", then: str = "") -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if value is not None:
        env["NUMBA_THREADING_LAYER"] = value
    return subprocess.run([sys.executable, "-c", RUN % (prelude, then)], env=env, capture_output=True, text=True, timeout=300)


def _expected(value: str | None) -> str:
    tbb = load_tbb()
    if value in ("omp", "workqueue"):
        return value
    if value == "threadsafe":
        return "tbb" if tbb else "omp"
    return "tbb" if tbb else "workqueue"  # unset, tbb, safe, forksafe, default


def _layer(stdout: str) -> str:
    return next(ln for ln in stdout.splitlines() if ln.startswith("LAYER ")).split()[1]


def _info_line(stdout: str) -> str:
    return next(ln for ln in stdout.splitlines() if ln.startswith("numba threading layer:"))


@pytest.mark.slow
@pytest.mark.parametrize("value", [None, *NUMBA_LAYERS], ids=lambda v: v or "unset")
def test_every_numba_threading_layer_runs_the_parallel_kernels(value):
    """... and ``meteornet info`` names the layer in use and why (unset: meteornet's default;
    a value: the environment's), in the same process after the kernel ran."""
    r = _run(value, then=INFO if value in (None, "workqueue") else "")
    assert r.returncode == 0, r.stderr
    assert _layer(r.stdout) == _expected(value)
    # running an op does not import torch._dynamo (2.5-4 s on this machine: meteornet.ops._register)
    assert "DYNAMO False" in r.stdout.splitlines()
    if value is None:
        want = "tbb (meteornet's default: oneTBB loads" if load_tbb() else "workqueue (meteornet's default where"
        assert _info_line(r.stdout).startswith(f"numba threading layer: {want}")
    elif value == "workqueue":
        assert _info_line(r.stdout) == "numba threading layer: workqueue (NUMBA_THREADING_LAYER=workqueue in the environment)"


@pytest.mark.slow
@pytest.mark.parametrize("value", ["TBB", " tbb "])
def test_the_layer_name_is_read_as_numba_reads_it(value):
    r = _run(value)
    assert r.returncode == 0, r.stderr
    assert _layer(r.stdout) == _expected("tbb")


@pytest.mark.slow
def test_an_unknown_layer_is_refused_by_name_at_the_first_op():
    """``meteornet info`` (before the op) says it is refused; the op raises."""
    r = _run("fast", prelude=INFO)
    assert r.returncode != 0
    assert _info_line(r.stdout).startswith("numba threading layer: refused: NUMBA_THREADING_LAYER='fast' is not")
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("ValueError: NUMBA_THREADING_LAYER='fast' is not a threading layer Numba knows")
    assert "tbb, omp, workqueue" in last


@pytest.mark.slow
@pytest.mark.parametrize("value", ["tbb", "safe"])
def test_a_tbb_only_layer_without_onetbb_is_refused_with_the_fix(value):
    r = _run(value, prelude="import meteornet.ops._backend as B; B.load_tbb = lambda: False")
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert f"NUMBA_THREADING_LAYER={value} needs Intel oneTBB" in last and "pip install tbb" in last


def test_a_layer_that_does_not_load_is_named(monkeypatch):
    """Numba's own "No threading layer could be loaded" (a multi-line message with a HINT)
    becomes one line naming the layer and what to set instead."""
    import numba

    from meteornet.ops import _backend

    def fail():
        raise ValueError("No threading layer could be loaded.\nHINT:\nIntel OpenMP is required")

    monkeypatch.setattr(numba, "get_num_threads", fail)
    monkeypatch.setattr(_backend, "_parallel_pid", None)
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with pytest.raises(ValueError, match=r"threading layer .* does not load here \(No threading layer could be "
                                             r"loaded\.; Intel OpenMP is required\): set NUMBA_THREADING_LAYER"):
            _backend.use_parallel()
    finally:
        torch.set_num_threads(n)
