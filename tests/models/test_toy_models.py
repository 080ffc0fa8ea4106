
import pytest
import torch

from meteornet.data.generated.toy import make_toy_particles
from meteornet.models import create_model
from meteornet.models.toy import voxelize


@pytest.mark.parametrize("grid", [10.0, 25.0, 50.0, 100.0, 150.0])
def test_faf_sparse_equals_dense_forward_and_backward(grid):
    """The sparse evaluation computes exactly the dense network: zero padding, bias and
    ReLU at empty voxels, border types, and the global max over everything."""
    data = make_toy_particles(32, 5)
    m = create_model("faf_toy", grid=grid).double()
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0, 0.3)
    x = data.points.double()
    a = m(x)
    ga = torch.autograd.grad(a.square().sum(), list(m.parameters()))
    b = m.dense_forward(x)
    gb = torch.autograd.grad(b.square().sum(), list(m.parameters()))
    assert torch.allclose(a, b, atol=1e-10)
    assert all(torch.allclose(u, v, atol=1e-9) for u, v in zip(ga, gb))


def test_faf_background_can_win_the_max():
    """With a large positive conv bias chain the background value is the maximum."""
    m = create_model("faf_toy", grid=10.0).double()
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0, 0.3)
        m.conv1.bias.fill_(2.0)
        m.conv2.weight.abs_()
    x = make_toy_particles(8, 1).points.double()
    assert torch.allclose(m(x), m.dense_forward(x), atol=1e-10)


def minknet_bruteforce(m, points):
    v, _ = voxelize(points, m.grid)
    B, T = v.shape[:2]
    out = []
    for b in range(B):
        sites = [tuple(v[b, t].tolist()) + (t,) for t in range(T)]
        def conv(feats, w, bias):
            res = []
            for i, si in enumerate(sites):
                acc = bias.clone()
                for j, sj in enumerate(sites):
                    d = [sj[a] - si[a] for a in range(4)]
                    if max(abs(x) for x in d) <= 1:
                        k = (d[0] + 1) * 27 + (d[1] + 1) * 9 + (d[2] + 1) * 3 + (d[3] + 1)
                        acc = acc + (w[k] * feats[j] if w.dim() == 2 else feats[j] @ w[k])
                res.append(torch.relu(acc))
            return torch.stack(res)
        a1 = conv([torch.tensor(1.0, dtype=points.dtype)] * T, m.w1, m.b1)
        a2 = conv(a1, m.w2, m.b2)
        out.append(m.fc(a2.amax(0)))
    return torch.stack(out)


@pytest.mark.parametrize("grid", [0.05, 1.0, 10.0])
def test_minknet_matches_bruteforce(grid):
    data = make_toy_particles(16, 2)
    m = create_model("minknet_toy", grid=grid).double()
    x = data.points.double()
    assert torch.allclose(m(x), minknet_bruteforce(m, x), atol=1e-10)


def test_minknet_sees_only_occupied_neighbours():
    """Two frames farther apart than one voxel do not interact: moving the far frame
    elsewhere (still far) changes nothing."""
    m = create_model("minknet_toy", grid=1.0).double()
    base = torch.tensor([[[[10.5, 10.5, 10.5]], [[10.5, 10.5, 10.5]], [[10.5, 10.5, 10.5]], [[50.5, 50.5, 50.5]]]]).double()
    moved = base.clone()
    moved[0, 3, 0] = torch.tensor([80.5, 20.5, 60.5])
    assert torch.allclose(m(base), m(moved))


def test_meteornet_toy_is_grid_free_and_translation_invariant():
    m = create_model("meteornet_toy").double().eval()
    x = make_toy_particles(8, 3).points.double()
    assert torch.allclose(m(x), m(x + 3.7), atol=1e-9)  # only offsets enter
    assert m(x).shape == (8, 4)


def test_bad_shapes():
    for name, kw in (("faf_toy", {"grid": 1.0}), ("minknet_toy", {"grid": 1.0}), ("meteornet_toy", {})):
        with pytest.raises(ValueError, match=r"takes points \(B, 4, 1, 3\)"):
            create_model(name, **kw)(torch.rand(2, 3, 1, 3))
