"""The untrained scene-flow baselines: the rigid fit and ICP recover a known rigid motion."""

import math

import pytest
import torch

from meteornet.reproduce.flow_baselines import ICPFlow, icp, rigid_fit


def _motion(yaw_deg: float, t):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64), torch.tensor(t, dtype=torch.float64)


def test_rigid_fit_equals_the_motion_that_made_the_pairs():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(200, 3, generator=g, dtype=torch.float64) * 5
    R, t = _motion(7.0, [0.8, -0.3, 0.1])
    Rf, tf = rigid_fit(a, a @ R.T + t)
    torch.testing.assert_close(Rf, R, atol=1e-10, rtol=0)
    torch.testing.assert_close(tf, t, atol=1e-10, rtol=0)
    assert torch.linalg.det(Rf) == pytest.approx(1.0)  # a rotation, never a reflection
    flat = a.clone()
    flat[:, 2] = 0  # planar points: the SVD alone could return a reflection
    Rp, _ = rigid_fit(flat, flat @ R.T + t)
    assert torch.linalg.det(Rp) == pytest.approx(1.0)


def test_icp_recovers_an_ego_motion_between_two_samplings_of_a_street_like_cloud():
    g = torch.Generator().manual_seed(1)
    # two walls along x (the facades), poles and boxes: structure in every direction
    walls = torch.cat([torch.stack([torch.rand(600, generator=g) * 40 - 20, torch.full((600,), sy),
                                    torch.rand(600, generator=g) * 6], 1) for sy in (-8.0, 9.0)])
    poles = torch.cat([torch.stack([torch.full((40,), px), torch.full((40,), py), torch.rand(40, generator=g) * 4], 1)
                       for px, py in ((-12, -5), (-3, 6), (4, -6), (13, 5))])
    world = torch.cat([walls, poles]).double()
    R, t = _motion(2.0, [-1.1, 0.05, 0.0])  # one revolution of a car at 11 m/s, turning slightly
    nxt = world @ R.T + t
    Ri, ti = icp(world, nxt)
    torch.testing.assert_close(Ri, R, atol=1e-6, rtol=0)
    torch.testing.assert_close(ti, t, atol=1e-5, rtol=0)
    flow = ICPFlow()(torch.stack([world, nxt])[None].float())
    torch.testing.assert_close(flow[0].double(), nxt - world, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match=r"ICPFlow needs points \(B, T >= 2, N, 3\)"):
        ICPFlow()(world[None, None].float())
