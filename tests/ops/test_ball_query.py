import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from meteornet.ops import (
    ball_query,
    ball_query_naive,
    farthest_point_sample,
    gather,
    spatiotemporal_ball_query,
    spatiotemporal_ball_query_naive,
)
from tests.conftest import DEVICE_BACKENDS
from tests.ops import reference as ref
from tests.ops.reference import random_cloud


def check(res, want, device):
    idx, cnt, d2 = want
    assert res.idx.device.type == device
    assert torch.equal(res.idx.cpu(), torch.from_numpy(idx))
    assert torch.equal(res.count.cpu(), torch.from_numpy(cnt))
    assert torch.equal(res.dists2.detach().cpu(), torch.from_numpy(d2))


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("kind", ["uniform", "slab", "lattice", "clustered"])
@pytest.mark.parametrize("mode", ["nearest", "first"])
@pytest.mark.parametrize(
    "B,N,M,radius,K",
    [
        (1, 1, 1, 0.5, 1),
        (2, 50, 20, 0.3, 8),
        (2, 300, 64, 0.2, 32),
        (3, 200, 30, 1e-4, 4),  # tiny radius: almost only exact duplicates
        (1, 120, 10, 100.0, 16),  # huge radius: everything in range, capped at K
        (2, 40, 10, 0.5, 64),  # K > N
    ],
)
def test_ball_query_matches_bruteforce(device, backend, kind, mode, B, N, M, radius, K, gen):
    points = random_cloud(gen, B, N, kind)
    query = torch.cat([points[:, : M // 2], random_cloud(gen, B, M - M // 2, kind) + 0.01], dim=1)
    res = ball_query(query.to(device), points.to(device), radius, K, mode=mode, backend=backend)
    check(res, ref.ball_query(query, points, [radius], K, mode=mode), device)


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("mode", ["nearest", "first"])
def test_ball_query_ragged_lengths(device, backend, mode, gen):
    points = random_cloud(gen, 3, 200, "uniform")
    query = random_cloud(gen, 3, 50, "uniform")
    plen, qlen = torch.tensor([200, 13, 0]), torch.tensor([50, 50, 7])
    res = ball_query(
        query.to(device), points.to(device), 0.3, 16, query_lengths=qlen, point_lengths=plen, mode=mode, backend=backend
    )
    check(res, ref.ball_query(query, points, [0.3], 16, qlen=qlen, plen=plen, mode=mode), device)
    assert (res.count[2] == 0).all() and (res.count[1, 7:] >= 0).all()
    assert (res.idx.cpu()[1] < 13).all()


def test_empty_neighbourhood_and_padding(gen):
    points = random_cloud(gen, 1, 100, "uniform")
    far = torch.full((1, 3, 3), 10.0)
    for backend in ("numba", "torch"):
        res = ball_query(far, points, 0.5, 8, backend=backend)
        assert (res.count == 0).all() and (res.idx == 0).all()
        assert not res.mask.any()
        assert torch.equal(res.dists2, ((points[0, 0] - far[0]) ** 2).sum(-1).view(1, 3, 1).expand(1, 3, 8))
    # padding repeats the nearest (nearest mode) or the first hit (first mode)
    pts = torch.tensor([[[0.3, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [5, 0, 0]]])
    q = torch.zeros(1, 1, 3)
    near = ball_query(q, pts, 1.0, 5)
    assert near.idx.tolist() == [[[1, 2, 0, 1, 1]]] and near.count.tolist() == [[3]]
    first = ball_query(q, pts, 1.0, 5, mode="first")
    assert first.idx.tolist() == [[[0, 1, 2, 0, 0]]]
    assert near.mask.tolist() == [[[True, True, True, False, False]]]


def test_radius_is_strict(gen):
    pts = torch.tensor([[[1.0, 0, 0], [0.5, 0, 0]]])
    q = torch.zeros(1, 1, 3)
    for backend in ("numba", "torch"):
        assert ball_query(q, pts, 1.0, 4, backend=backend).count.item() == 1
        assert ball_query(q, pts, 1.0000001, 4, backend=backend).count.item() == 2


@pytest.mark.parametrize("kind", ["uniform", "lattice"])
def test_nearest_mode_is_order_independent(kind, gen):
    points = random_cloud(gen, 2, 400, kind)
    query = random_cloud(gen, 2, 40, kind)
    perm = torch.randperm(400, generator=gen)
    a = ball_query(query, points, 0.3, 8)
    b = ball_query(query, points[:, perm], 0.3, 8)
    # same neighbour coordinates and distances, up to the order of exact ties
    assert torch.equal(a.count, b.count)
    assert torch.equal(a.dists2, b.dists2)
    pa = gather(points, a.idx)
    pb = gather(points[:, perm], b.idx)
    for i in range(2):
        for j in range(40):
            c = int(a.count[i, j])
            sa = sorted(map(tuple, pa[i, j, :c].tolist()))
            sb = sorted(map(tuple, pb[i, j, :c].tolist()))
            if kind == "uniform":  # no exact distance ties: identical sets
                assert sa == sb


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("mode", ["nearest", "first"])
@pytest.mark.parametrize("radius", [0.25, [0.15], [0.1, 0.2], [0.1, 0.2, 0.4], torch.tensor([0.2, 0.3])])
def test_spatiotemporal_direct_matches_bruteforce(device, backend, mode, radius, gen):
    B, T, n = 2, 4, 120
    points = random_cloud(gen, B, T * n, "uniform")
    ptime = torch.arange(T).repeat_interleave(n).expand(B, -1)
    idx = farthest_point_sample(points, 50)
    query = gather(points, idx)
    qtime = gather(ptime, idx)
    res = spatiotemporal_ball_query(
        query.to(device), points.to(device), radius, 24,
        query_time=qtime.to(device), point_time=ptime.to(device), mode=mode, backend=backend,
    )
    radii = radius.tolist() if isinstance(radius, torch.Tensor) else ([radius] if isinstance(radius, float) else radius)
    if isinstance(radius, float):
        radii = [radius] * T  # a single float applies to every offset
    check(res, ref.ball_query(query, points, radii, 24, qtime, ptime, mode=mode), device)
    # offsets beyond the list are never neighbours
    t_nb = gather(ptime, res.idx.cpu())
    dt = (t_nb - qtime.unsqueeze(-1)).abs()
    assert (dt[res.mask.cpu()] < len(radii)).all()


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("mode", ["nearest", "first"])
def test_spatiotemporal_chained_matches_bruteforce(device, backend, mode, gen):
    B, T, n = 2, 3, 150
    points = random_cloud(gen, B, T * n, "slab")
    ptime = torch.arange(T).repeat_interleave(n).expand(B, -1).contiguous()
    perm = torch.randperm(T * n, generator=gen)  # frames need not be contiguous
    points, ptime = points[:, perm], ptime[:, perm]
    qtime = torch.randint(0, T, (B, 40), generator=gen)
    query = random_cloud(gen, B, 40 * T, "slab").view(B, 40, T, 3)
    for radius in (0.4, [0.3, 0.5], [0.2, 0.3, 0.6]):
        res = spatiotemporal_ball_query(
            query.to(device), points.to(device), radius, 16,
            query_time=qtime.to(device), point_time=ptime.to(device), mode=mode, backend=backend,
        )
        radii = [radius] * T if isinstance(radius, float) else radius
        check(res, ref.ball_query(query, points, radii, 16, qtime, ptime, mode=mode), device)
    # the distance is measured to the query's position in the candidate's frame
    at = torch.gather(query, 2, gather(ptime, res.idx.cpu()).unsqueeze(-1).expand(-1, -1, -1, 3))
    assert torch.equal(res.dists2.cpu(), ((gather(points, res.idx.cpu()) - at) ** 2).sum(-1)) or torch.allclose(
        res.dists2.cpu(), ((gather(points, res.idx.cpu()) - at) ** 2).sum(-1)
    )


def test_spatiotemporal_with_one_frame_equals_ball_query(gen):
    points = random_cloud(gen, 2, 300, "uniform")
    query = random_cloud(gen, 2, 30, "uniform")
    z = lambda x: torch.zeros(x.shape[:2], dtype=torch.long)  # noqa: E731
    a = ball_query(query, points, 0.2, 10)
    b = spatiotemporal_ball_query(query, points, [0.2], 10, query_time=z(query), point_time=z(points))
    assert all(torch.equal(x, y) for x, y in zip(a, b))


def test_naive_equals_fast(gen):
    points = random_cloud(gen, 2, 500, "clustered")
    ptime = torch.randint(0, 3, (2, 500), generator=gen)
    query, qtime = points[:, :60], ptime[:, :60]
    kw = dict(query_time=qtime, point_time=ptime)
    a = spatiotemporal_ball_query(query, points, [0.05, 0.08, 0.1], 32, **kw)
    b = spatiotemporal_ball_query_naive(query, points, [0.05, 0.08, 0.1], 32, **kw)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert all(torch.equal(x, y) for x, y in zip(ball_query(query, points, 0.07, 8), ball_query_naive(query, points, 0.07, 8)))


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_dists_are_differentiable(backend, gen):
    points = random_cloud(gen, 2, 200, "uniform", torch.float64)
    query = points[:, :20] + 0.01
    ptime = torch.randint(0, 2, (2, 200), generator=gen)
    qtime = ptime[:, :20]
    cq = torch.rand(2, 20, 2, 3, generator=gen, dtype=torch.float64)
    for q in (query, cq):
        w = torch.rand(2, 20, 8, generator=gen, dtype=torch.float64)
        grads = []
        for fn, kw in ((spatiotemporal_ball_query, dict(backend=backend)), (spatiotemporal_ball_query_naive, {})):
            p = points.clone().requires_grad_()
            qq = q.clone().requires_grad_()
            res = fn(qq, p, [0.2, 0.3], 8, query_time=qtime, point_time=ptime, **kw)
            (res.dists2 * w).sum().backward()
            grads.append((p.grad, qq.grad))
        assert torch.allclose(grads[0][0], grads[1][0]) and torch.allclose(grads[0][1], grads[1][1])
        assert grads[0][0].abs().sum() > 0
    # and the search's distances equal the recomputed ones
    with torch.no_grad():
        fast = ball_query(query, points, 0.2, 8, backend=backend)
    slow = ball_query(query.requires_grad_(), points, 0.2, 8, backend=backend)
    assert torch.equal(fast.dists2, slow.dists2.detach())


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 60),
    m=st.integers(1, 20),
    k=st.integers(1, 12),
    radius=st.floats(0.01, 2.0),
    nr=st.integers(1, 3),
    T=st.integers(1, 3),
    seed=st.integers(0, 2**31),
    mode=st.sampled_from(["nearest", "first"]),
    chained=st.booleans(),
)
def test_property_random_spatiotemporal(n, m, k, radius, nr, T, seed, mode, chained):
    g = torch.Generator().manual_seed(seed)
    points = (torch.rand(1, n, 3, generator=g) * 2).round(decimals=1)  # coarse: ties and duplicates
    ptime = torch.randint(0, T, (1, n), generator=g)
    qtime = torch.randint(0, T, (1, m), generator=g)
    query = (torch.rand(1, m, T, 3, generator=g) * 2) if chained else (torch.rand(1, m, 3, generator=g) * 2)
    radii = [radius * (1 + 0.5 * i) for i in range(nr)]
    want = ref.ball_query(query, points, radii, k, qtime, ptime, mode=mode)
    for backend in ("numba", "torch"):
        res = spatiotemporal_ball_query(query, points, radii, k, query_time=qtime, point_time=ptime, mode=mode, backend=backend)
        check(res, want, "cpu")


def test_bad_inputs():
    p = torch.rand(2, 10, 3)
    q = torch.rand(2, 4, 3)
    t = torch.zeros(2, 10, dtype=torch.long)
    tq = torch.zeros(2, 4, dtype=torch.long)
    cases = [
        (lambda: ball_query(q, p[0], 0.1, 4), ValueError, r"points must have shape \(\?, \?, 3\)"),
        (lambda: ball_query(q[:1], p, 0.1, 4), ValueError, "query must have size 2 in dim 0"),
        (lambda: ball_query(q, p.double(), 0.1, 4), TypeError, "query and points must have one dtype"),
        (lambda: ball_query(q, p.long(), 0.1, 4), TypeError, "points must have a floating dtype"),
        (lambda: ball_query(q * float("nan"), p, 0.1, 4), ValueError, "query contains NaN or inf"),
        (lambda: ball_query(q, p, -0.1, 4), ValueError, "radius must be positive and finite, got -0.1"),
        (lambda: ball_query(q, p, 0.0, 4), ValueError, "radius must be positive and finite"),
        (lambda: ball_query(q, p, float("inf"), 4), ValueError, "radius must be positive and finite"),
        (lambda: ball_query(q, p, [0.1, 0.2], 4), ValueError, "radius must be a single float for ball_query"),
        (lambda: ball_query(q, p, "0.1", 4), TypeError, "radius must be a float or a sequence"),
        (lambda: ball_query(q, p, 0.1, 0), ValueError, "nsample must be >= 1, got 0"),
        (lambda: ball_query(q, p, 0.1, 2.0), TypeError, "nsample must be an int"),
        (lambda: ball_query(q, p, 0.1, 4, mode="any"), ValueError, "mode must be one of 'nearest', 'first'"),
        (lambda: ball_query(q, p[:, :0], 0.1, 4), ValueError, "points must hold at least one point"),
        (lambda: ball_query(q, p, 0.1, 4, point_lengths=torch.tensor([1, 11])), ValueError, "point_lengths must be <= 10"),
        (lambda: ball_query(q, p, 0.1, 4, query_lengths=torch.tensor([-1, 1])), ValueError, "query_lengths must be >= 0"),
        (lambda: spatiotemporal_ball_query(q, p, [0.1], 4, query_time=tq, point_time=None), ValueError, "needs query_time"),
        (lambda: spatiotemporal_ball_query(q, p, [0.1], 4, query_time=tq, point_time=t[:, :5]), ValueError, r"point_time must have shape \(2, 10\)"),
        (lambda: spatiotemporal_ball_query(q, p, [0.1], 4, query_time=tq.float(), point_time=t), TypeError, "query_time must have an integer dtype"),
        (lambda: spatiotemporal_ball_query(q, p, [0.1], 4, query_time=tq, point_time=t - 1), ValueError, "point_time must be >= 0"),
        (lambda: spatiotemporal_ball_query(q, p, [], 4, query_time=tq, point_time=t), ValueError, "radius must not be empty"),
        (lambda: spatiotemporal_ball_query(q, p, [0.1, -1], 4, query_time=tq, point_time=t), ValueError, "radius must be positive"),
        (
            lambda: spatiotemporal_ball_query(torch.rand(2, 4, 2, 3), p, [0.1], 4, query_time=tq, point_time=t + 2),
            ValueError,
            "point_time must be <= 1",
        ),
        (
            lambda: spatiotemporal_ball_query(torch.rand(2, 4, 2, 2), p, [0.1], 4, query_time=tq, point_time=t),
            ValueError,
            "query must have size 3 in dim 3",
        ),
    ]
    for fn, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            fn()


def test_frame_index_bound():
    p, q = torch.rand(1, 10, 3), torch.rand(1, 2, 3)
    t = torch.zeros(1, 10, dtype=torch.long)
    with pytest.raises(ValueError, match="point_time must be <= 65535"):
        spatiotemporal_ball_query(q, p, [0.1], 4, query_time=t[:, :2], point_time=t + 70000)
    with pytest.raises(ValueError, match="query_time must be <= 65535"):
        spatiotemporal_ball_query(q, p, [0.1], 4, query_time=t[:, :2] + 70000, point_time=t)


def test_half_precision_searches_in_float32(gen):
    points = random_cloud(gen, 2, 300, "uniform")
    query = random_cloud(gen, 2, 40, "uniform")
    for dtype in (torch.bfloat16, torch.float16):
        ph, qh = points.to(dtype), query.to(dtype)
        want = ref.ball_query(qh.float(), ph.float(), [0.2], 8)
        for backend in ("numba", "torch"):
            res = ball_query(qh, ph, 0.2, 8, backend=backend)
            assert torch.equal(res.idx, torch.from_numpy(want[0])) and torch.equal(res.count, torch.from_numpy(want[1]))
            assert res.dists2.dtype == dtype


def test_torch_backend_chunks_agree(gen, monkeypatch):
    """The torch (CUDA) path splits queries into chunks; the seams must not show."""
    from meteornet.ops import _backend

    points = random_cloud(gen, 2, 200, "clustered")
    ptime = torch.randint(0, 3, (2, 200), generator=gen)
    query, qtime = points[:, :50] + 0.01, ptime[:, :50]
    kw = dict(query_time=qtime, point_time=ptime)
    want = spatiotemporal_ball_query_naive(query, points, [0.1, 0.15], 8, **kw)
    monkeypatch.setattr(_backend, "query_chunk", lambda *a, **k: 7)
    got = spatiotemporal_ball_query(query, points, [0.1, 0.15], 8, backend="torch", **kw)
    assert all(torch.equal(a, b) for a, b in zip(got, want))
    from meteornet.ops import knn, knn_naive

    assert torch.equal(knn(query, points, 5, backend="torch").idx, knn_naive(query, points, 5).idx)
