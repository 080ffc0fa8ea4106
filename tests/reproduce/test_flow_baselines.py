"""The untrained scene-flow baselines."""

import pytest
import torch

from meteornet.reproduce.flow_baselines import ICPFlow
from tests.ops.test_rigid import motion, street


def test_icp_flow_moves_the_reference_frame_by_the_motion_to_the_next():
    world = street()
    R, t = motion(2.0, [-1.1, 0.05, 0.0])
    nxt = world @ R.T + t
    flow = ICPFlow()(torch.stack([world, nxt])[None].float())
    torch.testing.assert_close(flow[0].double(), nxt - world, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match=r"ICPFlow needs points \(B, T >= 2, N, 3\)"):
        ICPFlow()(world[None, None].float())
