import pytest
import torch

from meteornet.ops import idw_interpolate, idw_interpolate_naive
from tests.conftest import DEVICE_BACKENDS
from tests.ops import reference as ref
from tests.ops.reference import random_cloud


def idw_by_hand(query, points, values, k, p, plen=None):
    idx, d2 = ref.knn(query, points, k, plen=plen)
    idx, d2 = torch.from_numpy(idx), torch.from_numpy(d2).double()
    w = 1.0 / d2.sqrt() ** p
    w = w / w.sum(-1, keepdim=True)
    v = torch.stack([values[b, idx[b]] for b in range(len(values))])  # (B, M, k, C)
    return (w.unsqueeze(-1) * v.double()).sum(-2)


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("k,p", [(1, 2.0), (2, 2.0), (3, 2.0), (3, 1.0), (5, 3.5)])
def test_matches_formula(device, backend, k, p, gen):
    points = random_cloud(gen, 2, 60, "uniform")
    query = random_cloud(gen, 2, 25, "uniform")
    values = torch.randn(2, 60, 5, generator=gen)
    got = idw_interpolate(query.to(device), points.to(device), values.to(device), k, p, backend=backend).cpu()
    assert torch.allclose(got.double(), idw_by_hand(query, points, values, k, p), atol=1e-5)
    assert torch.allclose(got, idw_interpolate_naive(query, points, values, k, p), atol=1e-6)


def test_zero_distance_returns_the_value_exactly(gen):
    points = random_cloud(gen, 1, 50, "uniform")
    values = torch.randn(1, 50, 4, generator=gen)
    query = points[:, [3, 17, 42]].clone()
    got = idw_interpolate(query, points, values, 3)
    assert torch.equal(got, values[:, [3, 17, 42]])
    # coinciding with two points: their mean
    pts = torch.tensor([[[0.0, 0, 0], [0, 0, 0], [1, 0, 0]]])
    vals = torch.tensor([[[1.0], [3.0], [100.0]]])
    assert torch.equal(idw_interpolate(torch.zeros(1, 1, 3), pts, vals, 3), torch.tensor([[[2.0]]]))
    assert torch.isfinite(idw_interpolate(torch.zeros(1, 1, 3, requires_grad=True), pts, vals, 3)).all()


def test_constant_and_linear_fields(gen):
    points = random_cloud(gen, 2, 100, "uniform")
    query = random_cloud(gen, 2, 30, "uniform")
    const = torch.full((2, 100, 3), 0.7)
    assert torch.allclose(idw_interpolate(query, points, const, 2), torch.full((2, 30, 3), 0.7))
    # interpolating the coordinates themselves lands inside the neighbours' hull: bounded
    out = idw_interpolate(query, points, points, 3)
    assert ((out >= points.min(1, keepdim=True).values - 1e-6) & (out <= points.max(1, keepdim=True).values + 1e-6)).all()


def test_lengths(gen):
    points = random_cloud(gen, 2, 40, "uniform")
    query = random_cloud(gen, 2, 10, "uniform")
    values = torch.randn(2, 40, 3, generator=gen)
    plen = torch.tensor([40, 6])
    got = idw_interpolate(query, points, values, 3, point_lengths=plen)
    want = idw_by_hand(query, points, values, 3, 2.0, plen=plen)
    assert torch.allclose(got.double(), want, atol=1e-5)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_gradcheck(backend, gen):
    points = random_cloud(gen, 2, 12, "uniform", torch.float64).requires_grad_()
    query = random_cloud(gen, 2, 5, "uniform", torch.float64).requires_grad_()
    values = torch.randn(2, 12, 3, generator=gen, dtype=torch.float64).requires_grad_()
    for k, p in ((3, 2.0), (2, 1.5)):
        fn = lambda q, x, v: idw_interpolate(q, x, v, k, p, backend=backend)  # noqa: E731
        assert torch.autograd.gradcheck(fn, (query, points, values))


def test_bad_inputs():
    p, q, v = torch.rand(2, 10, 3), torch.rand(2, 4, 3), torch.rand(2, 10, 5)
    with pytest.raises(ValueError, match=r"values must have size 10 in dim 1"):
        idw_interpolate(q, p, v[:, :9])
    with pytest.raises(ValueError, match=r"values must have shape \(2, 10, \?\)"):
        idw_interpolate(q, p, v[0])
    with pytest.raises(ValueError, match="p must be a positive finite number"):
        idw_interpolate(q, p, v, 3, 0.0)
    with pytest.raises(ValueError, match="k must be >= 1"):
        idw_interpolate(q, p, v, 0)
    with pytest.raises(ValueError, match="values contains NaN or inf"):
        idw_interpolate(q, p, v * float("nan"))
