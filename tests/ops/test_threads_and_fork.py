"""The CPU kernels under one thread, in forked children and in DataLoader workers."""

import multiprocessing as mp
import threading

import pytest
import torch

from meteornet import ops


def _all_ops(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(2, 3000, 3, generator=g)
    t = torch.randint(0, 2, (2, 3000), generator=g)
    q = p[:, :300]
    return (
        ops.farthest_point_sample(p, 64),
        ops.ball_query(q, p, 0.1, 16).idx,
        ops.spatiotemporal_ball_query(q, p, [0.08, 0.1], 16, query_time=t[:, :300], point_time=t).idx,
        ops.knn(q, p, 3).idx,
    )


def test_one_thread_uses_serial_kernels_with_same_results():
    want = _all_ops()
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        got = _all_ops()
    finally:
        torch.set_num_threads(n)
    assert all(torch.equal(a, b) for a, b in zip(want, got))


def _parallel_calls():
    """One call of every parallel kernel, at sizes above the thresholds where they run."""
    from meteornet.ops._backend import MIN_PARALLEL_WORK as W

    n = 1 << 12
    big = torch.rand(1, n, 3)
    ops.farthest_point_sample(torch.rand(2, n, 3), min(n, W["fps"] // (2 * n) + 1))
    ops.ball_query(torch.rand(1, W["ball"] // 8 + 1, 3), big, 0.05, 8)
    ops.knn(torch.rand(1, W["knn"] // 3 + 1, 3), big, 3)


def _child(queue, threads):
    # torch's own OpenMP pool is not fork-safe (a child that runs a large parallel torch op
    # after the parent did may hang), so the ops' checks and bookkeeping in a child must not
    # run torch's parallel regions either; DataLoader workers run at one torch thread
    torch.set_num_threads(threads)
    _parallel_calls()
    queue.put([x.tolist() for x in _all_ops()])


@pytest.mark.parametrize("threads", [1, 2])
def test_forked_child_after_parallel_use(threads):
    """A forked child of a process that has run parallel kernels (no threading layer's pool
    survives a fork; GNU OpenMP's aborts the child): the dispatch runs the serial twins
    there and the child gets the parent's results, at one torch thread or at two."""
    _parallel_calls()  # the parent has now run parallel kernels
    want = [x.tolist() for x in _all_ops()]
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(queue, threads))
    proc.start()
    proc.join(120)
    assert proc.exitcode == 0, f"forked child died with exit code {proc.exitcode}"
    assert queue.get(timeout=5) == want


class _Clouds(torch.utils.data.Dataset):
    def __len__(self):
        return 4

    def __getitem__(self, i):
        p = torch.rand(1, 2000, 3, generator=torch.Generator().manual_seed(i))
        return ops.farthest_point_sample(p, 32)[0], ops.ball_query(p[:, :50], p, 0.1, 8).idx[0]


def test_dataloader_workers():
    _parallel_calls()
    serial = [_Clouds()[i] for i in range(4)]
    loader = torch.utils.data.DataLoader(_Clouds(), batch_size=None, num_workers=2, multiprocessing_context="fork")
    for (a, b), (c, d) in zip(loader, serial):
        assert torch.equal(a, c) and torch.equal(b, d)


def test_threads_calling_at_once_get_the_serial_results():
    """Three Python threads in the ops at once: one at a time runs the parallel kernels, the
    others the serial twins (Numba's workqueue layer admits one caller); results are those of
    one caller alone."""
    from meteornet.ops._backend import MIN_PARALLEL_WORK as W

    g = torch.Generator().manual_seed(3)
    big = torch.rand(2, 1 << 12, 3, generator=g)
    q = torch.rand(2, W["ball"] // 8 + 1, 3, generator=g)

    def work():
        return ops.ball_query(q, big, 0.05, 8).idx, ops.knn(q, big, 3).idx, ops.farthest_point_sample(big, 600)

    want = work()
    got, errors = [], []

    def run():
        try:
            for _ in range(3):
                got.append(work())
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=run) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors and len(got) == 9
    assert all(all(torch.equal(a, b) for a, b in zip(want, r)) for r in got)


@pytest.mark.parametrize("seed", range(4))
def test_parallel_kernels_equal_the_serial_twins(seed, monkeypatch):
    """Every op on its parallel kernel (thresholds at 0) equals the same op on one thread, on
    random batches with ragged lengths and a few queries per cloud."""
    from meteornet.ops import _backend

    g = torch.Generator().manual_seed(seed)
    B = int(torch.randint(1, 4, (1,), generator=g))
    N = int(torch.randint(50, 700, (1,), generator=g))
    M = int(torch.randint(1, 300, (1,), generator=g))
    p = torch.rand(B, N, 3, generator=g)
    q = torch.rand(B, M, 3, generator=g)
    plen = torch.randint(20, N + 1, (B,), generator=g)
    qlen = torch.randint(0, M + 1, (B,), generator=g)
    t = torch.randint(0, 3, (B, N), generator=g)
    tq = torch.randint(0, 3, (B, M), generator=g)

    def run():
        return (
            ops.farthest_point_sample(p, 16, lengths=plen),
            *ops.ball_query(q, p, 0.15, 8, query_lengths=qlen, point_lengths=plen),
            *ops.spatiotemporal_ball_query(q, p, [0.1, 0.15, 0.2], 8, query_time=tq, point_time=t,
                                           query_lengths=qlen, point_lengths=plen),
            *ops.knn(q, p, 5, query_lengths=qlen, point_lengths=plen),
        )

    n = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        want = run()
        torch.set_num_threads(2)
        for k in _backend.MIN_PARALLEL_WORK:
            monkeypatch.setitem(_backend.MIN_PARALLEL_WORK, k, 0)
        got = run()
    finally:
        torch.set_num_threads(n)
    for a, b in zip(want, got):
        assert torch.equal(a, b)


@pytest.mark.slow
def test_threading_layer_is_not_openmp():
    """The kernels' layer is tbb (where oneTBB loads) or workqueue, never OpenMP's
    busy-waiting pool, unless the user asks for it (see ``ops._backend``)."""
    import subprocess
    import sys

    code = ("import torch, numba; from meteornet import ops; torch.set_num_threads(2); "
            "ops.knn(torch.rand(1, 5000, 3), torch.rand(1, 2000, 3), 3); print(numba.threading_layer())")
    env = {k: v for k, v in __import__("os").environ.items() if k != "NUMBA_THREADING_LAYER"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.split()
    assert out[-1] in ("tbb", "workqueue")
    from meteornet.ops._backend import load_tbb

    if load_tbb():
        assert out[-1] == "tbb"
