"""The CPU kernels under one thread, in forked children and in DataLoader workers."""

import multiprocessing as mp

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


def _child(queue):
    queue.put([x.tolist() for x in _all_ops()])


def test_forked_child_after_parallel_use():
    """GNU OpenMP is not fork-safe: Numba aborts a forked child that launches a parallel
    kernel after the parent did. The dispatch must fall back to serial kernels there."""
    want = [x.tolist() for x in _all_ops()]  # the parent has now run parallel kernels
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(queue,))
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
    _all_ops()
    serial = [_Clouds()[i] for i in range(4)]
    loader = torch.utils.data.DataLoader(_Clouds(), batch_size=None, num_workers=2, multiprocessing_context="fork")
    for (a, b), (c, d) in zip(loader, serial):
        assert torch.equal(a, c) and torch.equal(b, d)
