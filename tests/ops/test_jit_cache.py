"""The numba kernels are compiled once per machine: a new process loads them from the
on-disk cache instead of compiling again."""

import pytest
import subprocess
import sys

SCRIPT = """
import torch
from meteornet import ops
from meteornet.ops import _numba_kernels as K
from meteornet.ops._backend import MIN_PARALLEL_WORK as W
p = torch.rand(1, 500, 3)
ops.farthest_point_sample(p, 10)
# sizes at the parallel thresholds, so that the parallel twins run
n = 1 << 12
ops.farthest_point_sample(torch.rand(2, n, 3), max(1, min(n, W["fps"] // (2 * n) + 1)))
big = torch.rand(1, n, 3)
ops.ball_query(torch.rand(1, W["ball"] // 8 + 1, 3), big, 0.05, 8)
ops.knn(torch.rand(1, W["knn"] // 3 + 1, 3), big, 3)
torch.set_num_threads(1)
ops.farthest_point_sample(torch.rand(2, 500, 3), 10)
ops.ball_query(p[:, :20], p, 0.1, 8)
ops.knn(p[:, :20], p, 3)
for f in (K.fps_one, K.fps_batch, K.fps_batch_serial, K.ball_query_cloud, K.ball_query_cloud_serial, K.knn_cloud, K.knn_cloud_serial):
    print(f.__name__, sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))
"""


def run() -> dict[str, tuple[int, int]]:
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout
    return {name: (int(h), int(m)) for name, h, m in (line.split() for line in out.strip().splitlines())}


@pytest.mark.slow
def test_second_process_loads_compiled_kernels_from_cache():
    run()  # compiles (or loads) and writes the cache
    stats = run()
    for name, (hits, misses) in stats.items():
        assert misses == 0 and hits >= 1, (name, hits, misses)
