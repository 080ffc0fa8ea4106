"""The Triton kernels (``backend="triton"``) against the naive references, on CPU under
Triton's interpreter (``TRITON_INTERPRET=1``): exact indices and counts, ties included, at
small sizes (the interpreter runs every program in Python)."""

import os

import pytest
import torch

os.environ["TRITON_INTERPRET"] = "1"  # read when triton is imported: before it is
pytest.importorskip("triton")

from .triton_interpreter import install  # noqa: E402

install()  # the same interpreted results in less time (see the module)

from meteornet import ops  # noqa: E402
from meteornet.ops import _backend  # noqa: E402

pytestmark = pytest.mark.slow  # every call runs in Triton's interpreter


def _eq(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b))


def _cloud(seed, B=2, N=60, grid=False):
    g = torch.Generator().manual_seed(seed)
    if grid:  # coordinates on a coarse grid: many equal distances, duplicate points
        return torch.randint(0, 4, (B, N, 3), generator=g).float() * 0.25
    return torch.rand(B, N, 3, generator=g)


@pytest.mark.parametrize("grid", [False, True])
@pytest.mark.parametrize("start", ["lexmin", "first", 7, "random"])
def test_fps_equals_naive(grid, start):
    p = _cloud(1, grid=grid)
    lens = torch.tensor([60, 23])
    kw = dict(lengths=lens, start=start)
    got = ops.farthest_point_sample(p, 20, backend="triton", generator=torch.Generator().manual_seed(5), **kw)
    want = ops.farthest_point_sample_naive(p, 20, generator=torch.Generator().manual_seed(5), **kw)
    assert torch.equal(got, want)


def test_fps_streaming_path_and_repeat(monkeypatch):
    """Clouds larger than FPS_RESIDENT_MAX stream blocks (scratch distances); allow_repeat
    cycles the sequence of a short cloud."""
    from meteornet.ops import _triton_kernels as TK

    monkeypatch.setattr(TK, "FPS_RESIDENT_MAX", 16)
    for grid in (False, True):
        p = _cloud(2, N=70, grid=grid)
        lens = torch.tensor([70, 9])
        for start in ("lexmin", "first"):
            got = ops.farthest_point_sample(p, 12, lengths=lens, start=start, allow_repeat=True, backend="triton")
            want = ops.farthest_point_sample_naive(p, 12, lengths=lens, start=start, allow_repeat=True)
            assert torch.equal(got, want)


def test_fps_distances_resident_path(monkeypatch):
    """Clouds above FPS_COORDS_RESIDENT_MAX keep only their distances in registers and read the
    coordinates again each iteration: the same samples."""
    from meteornet.ops import _triton_kernels as TK

    monkeypatch.setattr(TK, "FPS_COORDS_RESIDENT_MAX", 32)
    assert TK.fps_launch(60)[:3] == (True, True, 64) and TK.fps_launch(32)[:3] == (True, False, 32)
    for grid in (False, True):
        p = _cloud(6, N=60, grid=grid)
        lens = torch.tensor([60, 41])
        for start in ("lexmin", "first", 3):
            got = ops.farthest_point_sample(p, 25, lengths=lens, start=start, backend="triton")
            want = ops.farthest_point_sample_naive(p, 25, lengths=lens, start=start)
            assert torch.equal(got, want), (grid, start)


def test_fps_half_precision_input():
    p = _cloud(3).half()
    assert torch.equal(ops.farthest_point_sample(p, 10, backend="triton"), ops.farthest_point_sample_naive(p, 10))


@pytest.mark.parametrize("mode", ["nearest", "first"])
@pytest.mark.parametrize("grid", [False, True])
def test_ball_query_equals_naive(mode, grid):
    p = _cloud(4, grid=grid)
    q = _cloud(5, N=9, grid=grid)
    kw = dict(query_lengths=torch.tensor([9, 4]), point_lengths=torch.tensor([60, 31]), mode=mode)
    for radius, k in ((0.3, 4), (0.6, 8), (1e-3, 3), (5.0, 5)):  # few inside, many, none, all
        got = ops.ball_query(q, p, radius, k, backend="triton", **kw)
        want = ops.ball_query_naive(q, p, radius, k, **kw)
        assert _eq(got, want), (radius, k)


def test_spatiotemporal_direct_and_chained_equal_naive():
    g = torch.Generator().manual_seed(6)
    p = _cloud(6, N=48)
    q = _cloud(7, N=7)
    pt = torch.randint(0, 4, (2, 48), generator=g)
    qt = torch.randint(0, 3, (2, 7), generator=g)
    kw = dict(query_time=qt, point_time=pt, point_lengths=torch.tensor([48, 30]))
    for radius in ([0.2, 0.3], [0.25, 0.3, 0.35, 0.4], 0.3):  # offsets >= len(radius) never neighbours
        assert _eq(ops.spatiotemporal_ball_query(q, p, radius, 6, backend="triton", **kw),
                   ops.spatiotemporal_ball_query_naive(q, p, radius, 6, **kw))
    chained = torch.rand(2, 7, 4, 3, generator=g)  # a position per frame
    assert _eq(ops.spatiotemporal_ball_query(chained, p, [0.2, 0.3, 0.4], 6, backend="triton", **kw),
               ops.spatiotemporal_ball_query_naive(chained, p, [0.2, 0.3, 0.4], 6, **kw))


@pytest.mark.parametrize("grid", [False, True])
def test_knn_equals_naive(grid):
    p = _cloud(8, grid=grid)
    q = _cloud(9, N=11, grid=grid)
    for k, kw in ((1, {}), (5, dict(query_lengths=torch.tensor([11, 3]), point_lengths=torch.tensor([60, 5])))):
        assert _eq(ops.knn(q, p, k, backend="triton", **kw), ops.knn_naive(q, p, k, **kw))


def test_nsample_larger_than_block_and_gradients():
    """k above the scan block (several sorted merges per block) and distances that carry a
    gradient to the coordinates, as the other backends."""
    p = _cloud(10, B=1, N=40).requires_grad_()
    q = _cloud(11, B=1, N=3)
    got = ops.ball_query(q, p, 0.8, 40, backend="triton")
    want = ops.ball_query_naive(q, p, 0.8, 40)
    assert _eq(got, want)
    got.dists2.sum().backward()
    assert p.grad is not None and p.grad.abs().sum() > 0


def test_no_query_rows_and_float64_fallback():
    p = _cloud(12)
    empty = torch.zeros(2, 0, 3)
    assert ops.ball_query(empty, p, 0.2, 4, backend="triton").idx.shape == (2, 0, 4)
    assert ops.knn(empty, p, 2, backend="triton").idx.shape == (2, 0, 2)
    p64, q64 = p.double(), p[:, :5].double()  # float64 keys do not fit the packed sort: torch path
    assert _eq(ops.knn(q64, p64, 3, backend="triton"), ops.knn_naive(q64, p64, 3))


def test_backend_choice_errors(monkeypatch):
    p = _cloud(13)
    monkeypatch.setenv("TRITON_INTERPRET", "0")
    with pytest.raises(ValueError, match="TRITON_INTERPRET"):
        ops.knn(p, p, 2, backend="triton")
    monkeypatch.setattr(_backend, "_TRITON", False)
    with pytest.raises(ValueError, match=r"meteornet\[gpu\]"):
        ops.knn(p, p, 2, backend="triton")
    assert _backend.resolve("auto", torch.device("cpu")) == "numba"
    assert _backend.resolve("auto", torch.device("cuda")) == "torch"  # no triton: pure torch
    monkeypatch.setattr(_backend, "_TRITON", True)
    assert _backend.resolve("auto", torch.device("cuda")) == "triton"


def test_environment_picks_the_backend_of_auto_calls(monkeypatch):
    monkeypatch.setenv("METEORNET_OPS_BACKEND", "torch")
    assert _backend.resolve("auto", torch.device("cpu")) == "torch"
    assert _backend.resolve("numba", torch.device("cpu")) == "numba"  # a named backend wins
    monkeypatch.setenv("METEORNET_OPS_BACKEND", "cuda")
    with pytest.raises(ValueError, match="METEORNET_OPS_BACKEND"):
        _backend.resolve("auto", torch.device("cpu"))


def test_gpu_ops_benchmark_rehearses_under_the_interpreter(tmp_path):
    """``bench_ops.py --device cuda``'s table, run at a tiny size under the interpreter: every
    Triton row identical to the CPU kernels (the script is ready for a GPU)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    md = tmp_path / "ops.md"
    env = dict(os.environ, TRITON_INTERPRET="1")
    # the script as __main__, in a process whose interpreter is this module's faster one
    code = ("import runpy, sys; sys.path.insert(0, sys.argv[1]); import triton_interpreter; triton_interpreter.install(); "
            "sys.argv = sys.argv[2:]; runpy.run_path(sys.argv[0], run_name='__main__')")
    script = root / "benchmarks" / "bench_ops.py"
    res = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent), str(script), "--triton-rehearsal",
                          "--markdown", str(md)], capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = [line for line in md.read_text().splitlines() if line.startswith("| meteornet")]
    assert len(rows) == 10 and all(line.endswith("| identical |") for line in rows), rows
