import math

import pytest
import torch

from meteornet.ops import chain_flow, chain_flow_at, chain_flow_naive
from tests.conftest import DEVICE_BACKENDS


def rotation_z(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def rigid_sequence(gen, B=2, T=4, N=300):
    """Frame t holds the same body under the rigid motion A_t(x) = R_t x + c_t, with the
    points of every frame in a different random order (no index correspondence).
    Returns points (B, T, N, 3), body coordinates (B, T, N, 3) and the motions."""
    body = torch.rand(B, N, 3, generator=gen, dtype=torch.float64) * 2
    Rs = [rotation_z(0.15 * t) for t in range(T)]
    cs = [torch.tensor([0.3 * t, -0.1 * t, 0.05 * t * t], dtype=torch.float64) for t in range(T)]
    pts, src = [], []
    for t in range(T):
        perm = torch.randperm(N, generator=gen)
        x0 = body[:, perm]
        src.append(x0)
        pts.append(x0 @ Rs[t].T + cs[t])
    return torch.stack(pts, 1), torch.stack(src, 1), Rs, cs


def apply(x0, R, c):
    return x0 @ R.T + c


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("use_forward", [False, True])
def test_rigid_motion_is_exact(device, backend, use_forward, gen):
    points, body, Rs, cs = rigid_sequence(gen)
    B, T, N, _ = points.shape
    bflow = torch.zeros_like(points)
    fflow = torch.zeros_like(points)
    for t in range(T):
        if t > 0:
            bflow[:, t] = apply(body[:, t], Rs[t - 1], cs[t - 1]) - points[:, t]
        if t < T - 1:
            fflow[:, t] = apply(body[:, t], Rs[t + 1], cs[t + 1]) - points[:, t]
    out = chain_flow(
        points.to(device), bflow.to(device), forward_flow=fflow.to(device) if use_forward else None, backend=backend
    ).cpu()
    assert out.shape == (B, T, N, T, 3)
    for t in range(T):
        for s in range(T):
            want = apply(body[:, t], Rs[s], cs[s])  # the body point of (t, i) seen in frame s
            assert torch.allclose(out[:, t, :, s], want, atol=1e-9), (t, s)


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
def test_translation_with_independent_sampling(device, backend, gen):
    """Every frame samples the moving body anew (no point recurs): with a constant
    velocity v the estimate of a frame-t point in frame s is x + (s - t) v, each
    displacement counted once (the original loader double-counted offsets >= 2)."""
    B, T, N = 1, 4, 400
    v = torch.tensor([0.4, -0.2, 0.1])
    points = torch.stack([torch.rand(B, N, 3, generator=gen) + t * v for t in range(T)], 1)
    bflow = (-v).expand(B, T, N, 3).clone()
    out = chain_flow(points.to(device), bflow.to(device), backend=backend).cpu()
    for t in range(T):
        for s in range(T):
            assert torch.allclose(out[:, t, :, s], points[:, t] + (s - t) * v, atol=1e-5), (t, s)


@pytest.mark.parametrize("use_forward", [False, True])
def test_matches_naive_on_random_flows(use_forward, gen):
    B, T, N = 2, 4, 120
    points = torch.rand(B, T, N, 3, generator=gen)
    bflow = 0.05 * torch.randn(B, T, N, 3, generator=gen)
    fflow = 0.05 * torch.randn(B, T, N, 3, generator=gen) if use_forward else None
    lengths = torch.tensor([[120, 100, 80, 120], [50, 120, 120, 7]])
    for k, p in ((2, 2.0), (3, 1.0)):
        a = chain_flow(points, bflow, forward_flow=fflow, lengths=lengths, k=k, p=p)
        b = chain_flow_naive(points, bflow, forward_flow=fflow, lengths=lengths, k=k, p=p)
        assert torch.allclose(a, b, atol=1e-6)
        for t in range(T):
            assert torch.equal(a[:, t, :, t], points[:, t])


@pytest.mark.slow
def test_gradients_reach_flows_and_points(gen):
    B, T, N = 1, 3, 30
    points = torch.rand(B, T, N, 3, generator=gen, dtype=torch.float64).requires_grad_()
    bflow = (0.05 * torch.randn(B, T, N, 3, generator=gen, dtype=torch.float64)).requires_grad_()
    out = chain_flow(points, bflow)
    out.sum().backward()
    assert bflow.grad[:, 1:].abs().sum() > 0 and torch.isfinite(bflow.grad).all()
    assert points.grad.abs().sum() > 0
    assert torch.autograd.gradcheck(lambda f: chain_flow(points.detach(), f), (bflow.detach().requires_grad_(),))


def test_single_frame_is_identity(gen):
    points = torch.rand(2, 1, 10, 3, generator=gen)
    out = chain_flow(points, torch.zeros_like(points))
    assert torch.equal(out[:, 0, :, 0], points[:, 0])


def test_bad_inputs():
    p = torch.rand(2, 3, 10, 3)
    with pytest.raises(ValueError, match=r"points must have shape \(\?, \?, \?, 3\)"):
        chain_flow(p[0], p[0])
    with pytest.raises(ValueError, match="backward_flow must have size 10 in dim 2"):
        chain_flow(p, p[:, :, :5])
    with pytest.raises(ValueError, match="forward_flow must have size 3 in dim 1"):
        chain_flow(p, p, forward_flow=p[:, :2])
    with pytest.raises(ValueError, match=r"lengths must have shape \(2, 3\)"):
        chain_flow(p, p, lengths=torch.tensor([10, 10]))
    with pytest.raises(ValueError, match=r"lengths\[:, 1\] must be <= 10"):
        chain_flow(p, p, lengths=torch.tensor([[10, 11, 10], [1, 1, 1]]))
    with pytest.raises(ValueError, match="k must be >= 1"):
        chain_flow(p, p, k=0)
    with pytest.raises(ValueError, match="backward_flow contains NaN or inf"):
        chain_flow(p, p * float("inf"))


@pytest.mark.parametrize("use_forward", [False, True])
def test_chain_flow_at_equals_chain_flow_gathered(use_forward, gen):
    for T in (1, 2, 3, 4):
        B, N, M = 2, 120, 40
        points = torch.rand(B, T, N, 3, generator=gen, dtype=torch.float64)
        bflow = 0.05 * torch.randn(B, T, N, 3, generator=gen, dtype=torch.float64)
        fflow = 0.05 * torch.randn(B, T, N, 3, generator=gen, dtype=torch.float64) if use_forward else None
        lengths = torch.tensor([[N] * T, [N - 30 + 7 * t for t in range(T)]])
        valid = [torch.cat([t * N + torch.arange(int(lengths[b, t])) for t in range(T)]) for b in range(B)]
        idx = torch.stack([v[torch.randperm(len(v), generator=gen)[:M]] for v in valid])  # valid points only
        full = chain_flow(points, bflow, forward_flow=fflow, lengths=lengths).reshape(B, T * N, T, 3)
        want = torch.gather(full, 1, idx.view(B, M, 1, 1).expand(-1, -1, T, 3))
        got = chain_flow_at(points, bflow, idx, forward_flow=fflow, lengths=lengths)
        assert got.shape == (B, M, T, 3)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12)


def test_chain_flow_at_gradients_and_errors(gen):
    B, T, N = 1, 3, 60
    points = torch.rand(B, T, N, 3, generator=gen, dtype=torch.float64)
    bflow = (0.05 * torch.randn(B, T, N, 3, generator=gen, dtype=torch.float64)).requires_grad_()
    idx = torch.tensor([[5, 70, 130, 179]])
    g1 = torch.autograd.grad(chain_flow_at(points, bflow, idx).square().sum(), bflow)[0]
    full = chain_flow(points, bflow).reshape(B, T * N, T, 3)[:, idx[0]]
    g2 = torch.autograd.grad(full.square().sum(), bflow)[0]
    torch.testing.assert_close(g1, g2)
    with pytest.raises(ValueError, match=r"index holds values outside \[0, 180\)"):
        chain_flow_at(points, bflow.detach(), torch.tensor([[180]]))
    with pytest.raises(ValueError, match=r"index must be an integer tensor of shape \(1, M\)"):
        chain_flow_at(points, bflow.detach(), torch.tensor([3.0]))
