"""FlowNet3D's flow embedding and set upconv: neighbour rules of the original code, checked
against brute-force references on random inputs."""

import pytest
import torch

from meteornet.nn import FlowEmbedding, SetUpConv


def brute_knn(q, p, k):
    d = ((q[:, :, None] - p[:, None]) ** 2).sum(-1)
    return d.argsort(dim=-1, stable=True)[..., :k], d


def brute_upconv(m: SetUpConv, xyz1, xyz2, f1, f2, knn: bool):
    """Per fine point, the pooled feature by a loop over the rule."""
    B, N1 = xyz1.shape[:2]
    idx, d = brute_knn(xyz1, xyz2, m.nsample)
    out = []
    for b in range(B):
        rows = []
        for i in range(N1):
            nbr = idx[b, i] if knn else idx[b, i][d[b, i, idx[b, i]] < m.radius**2]
            if len(nbr) == 0:
                rows.append(torch.zeros(m.mlp.out_channels))
                continue
            x = torch.cat([f2[b, nbr], xyz2[b, nbr] - xyz1[b, i]], dim=-1)
            rows.append(m.mlp(x).amax(0))
        out.append(torch.stack(rows))
    x = torch.cat([torch.stack(out), f1], dim=-1)
    return m.mlp2(x)


@pytest.mark.parametrize("knn", [True, False])
def test_set_upconv_equals_its_rule(knn, gen):
    torch.manual_seed(0)
    m = SetUpConv(0.15, 4, 5, 2, (8, 8), (6,), knn=knn).eval()
    xyz1, xyz2 = torch.rand(2, 40, 3, generator=gen), torch.rand(2, 12, 3, generator=gen)
    f1, f2 = torch.randn(2, 40, 2, generator=gen), torch.randn(2, 12, 5, generator=gen)
    with torch.no_grad():
        got = m(xyz1, xyz2, f1, f2)
        want = brute_upconv(m, xyz1, xyz2, f1, f2, knn)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    if not knn:  # radius 0.15 among 12 points: some fine points have no coarse point near
        _, mask = m.neighbours(xyz1, xyz2)
        assert (~mask.any(-1)).any() and mask.any(-1).any()


def test_set_upconv_knn_is_the_default_and_never_empty(gen):
    m = SetUpConv(1e-3, 8, 4, 0, (), (4,))  # a radius that finds nothing
    assert m.knn
    idx, mask = m.neighbours(torch.rand(1, 30, 3, generator=gen), torch.rand(1, 5, 3, generator=gen))
    assert mask is None and idx.shape == (1, 30, 5)  # k capped at the coarse count


def test_set_upconv_radius_mode_empty_rows_get_zeros_not_point_0(gen):
    """A fine point far from every coarse point receives zeros, whatever coarse point 0 holds."""
    m = SetUpConv(0.1, 4, 3, 0, (), (), knn=False).eval()  # no MLPs: the pooled [f2, dx] itself
    xyz2 = torch.rand(1, 6, 3, generator=gen)
    xyz1 = torch.cat([xyz2[:, :1] + 0.01, torch.full((1, 1, 3), 50.0)], dim=1)
    f2 = torch.randn(1, 6, 3, generator=gen) + 10
    out = m(xyz1, xyz2, None, f2)
    assert torch.equal(out[0, 1], torch.zeros(6))
    torch.testing.assert_close(out[0, 0, :3], f2[0, 0])


@pytest.mark.parametrize("knn", [True, False])
def test_flow_embedding_neighbours_follow_the_original(knn, gen):
    """kNN, or the ball where it is full and kNN where it is not (tf.where(cnt > nsample-1, ...))."""
    m = FlowEmbedding(0.25, 6, 4, (8,), knn=knn)
    xyz1, xyz2 = torch.rand(2, 30, 3, generator=gen), torch.rand(2, 50, 3, generator=gen)
    got = m.neighbours(xyz1, xyz2)
    idx, d = brute_knn(xyz1, xyz2, 6)
    if knn:
        assert torch.equal(got, idx)
        return
    full = (d < 0.25**2).sum(-1) >= 6
    assert full.any() and (~full).any()
    # full balls: the 6 nearest within the radius are the 6 nearest overall
    assert torch.equal(got, idx)


def test_flow_embedding_pools_over_its_neighbours(gen):
    m = FlowEmbedding(10.0, 5, 3, (7, 7)).eval()
    xyz1, xyz2 = torch.rand(1, 9, 3, generator=gen), torch.rand(1, 11, 3, generator=gen)
    f1, f2 = torch.randn(1, 9, 3, generator=gen), torch.randn(1, 11, 3, generator=gen)
    with torch.no_grad():
        got = m(xyz1, xyz2, f1, f2)
        idx, _ = brute_knn(xyz1, xyz2, 5)
        want = torch.stack([m.mlp(torch.cat([xyz2[0, idx[0, i]] - xyz1[0, i], f2[0, idx[0, i]],
                                              f1[0, i].expand(5, 3)], -1)).amax(0) for i in range(9)])
    torch.testing.assert_close(got[0], want, atol=1e-5, rtol=1e-5)
