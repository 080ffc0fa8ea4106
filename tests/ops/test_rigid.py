"""Rigid motion between clouds: the Kabsch fit, ICP and the rigid backward flow recover a known motion."""

import math

import pytest
import torch

from meteornet.ops.rigid import icp, rigid_backward_flow, rigid_fit


def motion(yaw_deg: float, t):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64), torch.tensor(t, dtype=torch.float64)


def street(seed: int = 1) -> torch.Tensor:
    """Two facades along x, poles and nothing else: structure in every direction."""
    g = torch.Generator().manual_seed(seed)
    walls = torch.cat([torch.stack([torch.rand(600, generator=g) * 40 - 20, torch.full((600,), sy),
                                    torch.rand(600, generator=g) * 6], 1) for sy in (-8.0, 9.0)])
    poles = torch.cat([torch.stack([torch.full((40,), px), torch.full((40,), py), torch.rand(40, generator=g) * 4], 1)
                       for px, py in ((-12, -5), (-3, 6), (4, -6), (13, 5))])
    return torch.cat([walls, poles]).double()


def test_rigid_fit_equals_the_motion_that_made_the_pairs():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(200, 3, generator=g, dtype=torch.float64) * 5
    R, t = motion(7.0, [0.8, -0.3, 0.1])
    Rf, tf = rigid_fit(a, a @ R.T + t)
    torch.testing.assert_close(Rf, R, atol=1e-10, rtol=0)
    torch.testing.assert_close(tf, t, atol=1e-10, rtol=0)
    flat = a.clone()
    flat[:, 2] = 0  # planar points: the SVD alone could return a reflection
    Rp, _ = rigid_fit(flat, flat @ R.T + t)
    assert torch.linalg.det(Rp) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="rigid_fit needs two"):
        rigid_fit(a[:2], a[:2])


def test_icp_recovers_an_ego_motion_between_two_views_of_a_street():
    world = street()
    R, t = motion(2.0, [-1.1, 0.05, 0.0])  # one revolution of a car at 11 m/s, turning slightly
    Ri, ti = icp(world, world @ R.T + t)
    torch.testing.assert_close(Ri, R, atol=1e-6, rtol=0)
    torch.testing.assert_close(ti, t, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"icp needs \(n, 3\) and \(m, 3\) clouds"):
        icp(world[None], world)


def test_rigid_backward_flow_moves_each_frame_onto_the_one_before():
    world = street(2)
    R, t = motion(-1.5, [-0.9, 0.0, 0.0])
    frames = [world]
    for _ in range(2):  # the sensor drives on: each frame is the one before seen from 0.9 m further
        frames.append(frames[-1] @ R.T + t)
    pts = torch.stack(frames)[None].float()  # (1, 3, N, 3)
    bf = rigid_backward_flow(pts)
    assert bf.shape == pts.shape and bf[0, 0].abs().max() == 0  # frame 0 has no frame before it here
    for k in (1, 2):  # frame k + its backward flow = the same points in frame k-1
        torch.testing.assert_close((pts[0, k] + bf[0, k]).double(), frames[k - 1], atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match=r"rigid_backward_flow needs points \(B, T, N, 3\)"):
        rigid_backward_flow(pts[0])
