import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from meteornet.ops import knn, knn_naive
from tests.conftest import DEVICE_BACKENDS
from tests.ops import reference as ref
from tests.ops.reference import random_cloud


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("kind", ["uniform", "slab", "lattice", "clustered"])
@pytest.mark.parametrize("B,N,M,k", [(1, 1, 3, 1), (2, 50, 40, 3), (2, 400, 100, 16), (1, 30, 10, 30)])
def test_matches_bruteforce(device, backend, kind, B, N, M, k, gen):
    points = random_cloud(gen, B, N, kind)
    query = random_cloud(gen, B, M, kind)
    res = knn(query.to(device), points.to(device), k, backend=backend)
    idx, d2 = ref.knn(query, points, k)
    assert torch.equal(res.idx.cpu(), torch.from_numpy(idx))
    assert torch.equal(res.dists2.cpu(), torch.from_numpy(d2))


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_queries_far_outside_and_degenerate_clouds(backend, gen):
    line = torch.zeros(1, 100, 3)
    line[0, :, 0] = torch.linspace(0, 1, 100)
    same = torch.full((1, 20, 3), 0.5)
    plane = random_cloud(gen, 1, 200, "uniform")
    plane[..., 2] = 0
    for points in (line, same, plane):
        query = torch.cat([random_cloud(gen, 1, 10, "uniform") * 50 - 25, points[:, :5]], dim=1)
        for k in (1, 3, points.shape[1]):
            res = knn(query, points, k, backend=backend)
            idx, d2 = ref.knn(query, points, k)
            assert torch.equal(res.idx, torch.from_numpy(idx))


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
def test_lengths(device, backend, gen):
    points = random_cloud(gen, 3, 100, "uniform")
    query = random_cloud(gen, 3, 20, "uniform")
    plen, qlen = torch.tensor([100, 5, 40]), torch.tensor([20, 3, 0])
    res = knn(query.to(device), points.to(device), 5, point_lengths=plen, query_lengths=qlen, backend=backend)
    idx, _ = ref.knn(query, points, 5, plen=plen)
    for b in range(3):
        q = int(qlen[b])
        assert torch.equal(res.idx.cpu()[b, :q], torch.from_numpy(idx[b, :q]))
        assert (res.idx.cpu()[b, q:] == 0).all()


def test_gradient_and_naive(gen):
    points = random_cloud(gen, 2, 80, "uniform", torch.float64).requires_grad_()
    query = random_cloud(gen, 2, 30, "uniform", torch.float64).requires_grad_()
    fast = knn(query, points, 4)
    slow = knn_naive(query, points, 4)
    assert torch.equal(fast.idx, slow.idx)
    w = torch.rand(2, 30, 4, generator=gen, dtype=torch.float64)
    g1 = torch.autograd.grad((fast.dists2 * w).sum(), (query, points), retain_graph=True)
    g2 = torch.autograd.grad((slow.dists2 * w).sum(), (query, points))
    assert all(torch.allclose(a, b) for a, b in zip(g1, g2))
    # d(d2)/dq = 2 (q - p) for the nearest neighbour, by hand
    q = query.detach()[0, 0]
    p = points.detach()[0, fast.idx[0, 0, 0]]
    g = torch.autograd.grad(fast.dists2[0, 0, 0], query, retain_graph=True)[0][0, 0]
    assert torch.allclose(g, 2 * (q - p))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 80), m=st.integers(1, 30), k=st.integers(1, 10), seed=st.integers(0, 2**31), scale=st.sampled_from([1e-3, 1.0, 1e3]))
def test_property(n, m, k, seed, scale):
    k = min(k, n)
    g = torch.Generator().manual_seed(seed)
    points = (torch.rand(1, n, 3, generator=g) * 4).round() * scale
    query = (torch.rand(1, m, 3, generator=g) * 6 - 1) * scale
    idx, d2 = ref.knn(query, points, k)
    for backend in ("numba", "torch"):
        res = knn(query, points, k, backend=backend)
        assert torch.equal(res.idx, torch.from_numpy(idx))
        assert torch.equal(res.dists2, torch.from_numpy(d2))


def test_bad_inputs():
    p, q = torch.rand(2, 10, 3), torch.rand(2, 4, 3)
    with pytest.raises(ValueError, match="k=11 exceeds the 10 points of cloud 0"):
        knn(q, p, 11)
    with pytest.raises(ValueError, match="k=3 exceeds the 2 points of cloud 1"):
        knn(q, p, 3, point_lengths=torch.tensor([10, 2]))
    with pytest.raises(ValueError, match="k must be >= 1"):
        knn(q, p, 0)
    with pytest.raises(ValueError, match="query must have size 2 in dim 0"):
        knn(q[:1], p, 1)
    with pytest.raises(ValueError, match=r"query must have shape \(2, \?, 3\)"):
        knn(q[0], p, 1)
    with pytest.raises(TypeError, match="points must have a floating dtype"):
        knn(q, p.int(), 1)
    with pytest.raises(ValueError, match="points contains NaN or inf"):
        knn(q, p / 0, 1)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_padded_query_rows_are_zero_and_carry_no_gradient(backend, gen):
    """A loss summed over every row must not send gradient through padding (PyTorch3D's
    knn_points returns 0 there): padded query rows get index 0, distance 0, zero gradient."""
    q = torch.rand(2, 6, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    p = torch.rand(2, 9, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    qlen = torch.tensor([6, 4])
    out = knn(q, p, 3, query_lengths=qlen, backend=backend)
    assert torch.equal(out.dists2[1, 4:], torch.zeros(2, 3, dtype=torch.float64))
    assert torch.equal(out.idx[1, 4:], torch.zeros(2, 3, dtype=torch.long))
    out.dists2.sum().backward()
    assert torch.equal(q.grad[1, 4:], torch.zeros(2, 3, dtype=torch.float64))
    ref = knn(q[1:, :4].detach(), p[1:].detach(), 3, backend=backend)
    torch.testing.assert_close(out.dists2[1, :4], ref.dists2[0])
