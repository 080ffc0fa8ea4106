import pytest
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"

SCRIPT = """
import torch
torch.set_num_threads({threads})
from meteornet import ops
pts = torch.rand(2, 300, 3) * 5
time = torch.arange(3).repeat_interleave(100).expand(2, 300)
ops.knn(pts[:, :40], pts, 3)
ops.ball_query(pts[:, :40], pts, 1.0, 8)
ops.spatiotemporal_ball_query(pts[:, :40], pts, [1.0, 1.5, 2.0], 8, query_time=time[:, :40], point_time=time)
ops.farthest_point_sample(pts, 20)
ops.farthest_point_sample(pts[:1], 20)
print(torch.get_num_threads())
"""


@pytest.mark.slow
def test_kernels_leave_torch_threads_alone():
    """Numba's OpenMP layer (shared libgomp) used to reset torch's thread count to
    NUMBA_NUM_THREADS when a cached kernel first ran: a one-thread run silently went on with
    two, and its float results depended on whether the kernel cache was cold or warm. The
    kernels are compiled into the cache first (here, or loaded if the suite's start did), so
    that each process below loads every kernel from it."""
    import torch

    from meteornet.ops.warmup import compile_cpu_kernels

    compile_cpu_kernels((torch.float32,))
    import os

    cache = {k: os.environ[k] for k in ("NUMBA_CACHE_DIR",) if k in os.environ}  # the cache just filled
    for threads in (1, 2):
        out = subprocess.run([sys.executable, "-c", SCRIPT.format(threads=threads)], capture_output=True, text=True,
                             env={"PYTHONPATH": str(SRC), "PATH": "", **cache}, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.split()[-1] == str(threads)
