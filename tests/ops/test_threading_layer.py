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
"""


def _run(value: str | None, prelude: str = "") -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if value is not None:
        env["NUMBA_THREADING_LAYER"] = value
    return subprocess.run([sys.executable, "-c", RUN % prelude], env=env, capture_output=True, text=True, timeout=300)


def _expected(value: str | None) -> str:
    tbb = load_tbb()
    if value in ("omp", "workqueue"):
        return value
    if value == "threadsafe":
        return "tbb" if tbb else "omp"
    return "tbb" if tbb else "workqueue"  # unset, tbb, safe, forksafe, default


@pytest.mark.slow
@pytest.mark.parametrize("value", [None, *NUMBA_LAYERS], ids=lambda v: v or "unset")
def test_every_numba_threading_layer_runs_the_parallel_kernels(value):
    r = _run(value)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[-1] == _expected(value)


@pytest.mark.slow
@pytest.mark.parametrize("value", ["TBB", " tbb "])
def test_the_layer_name_is_read_as_numba_reads_it(value):
    r = _run(value)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[-1] == _expected("tbb")


@pytest.mark.slow
def test_an_unknown_layer_is_refused_by_name_at_the_first_op():
    r = _run("fast")
    assert r.returncode != 0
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


@pytest.mark.slow
@pytest.mark.parametrize("value", [None, "workqueue", "nonsense"], ids=["unset", "workqueue", "nonsense"])
def test_info_prints_the_layer_in_use_and_why(value):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if value:
        env["NUMBA_THREADING_LAYER"] = value
    r = subprocess.run([sys.executable, "-m", "meteornet", "info"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("numba threading layer:"))
    if value is None:
        want = "tbb (meteornet's default: oneTBB loads" if load_tbb() else "workqueue (meteornet's default where"
        assert line.startswith(f"numba threading layer: {want}")
    elif value == "workqueue":
        assert line == "numba threading layer: workqueue (NUMBA_THREADING_LAYER=workqueue in the environment)"
    else:
        assert line.startswith("numba threading layer: refused: NUMBA_THREADING_LAYER='nonsense' is not")
