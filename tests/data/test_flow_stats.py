"""Level statistics of scene-flow data and the radius rule, against brute force."""

import pytest
import torch

from meteornet import ops
from meteornet.data.pipeline.flow_stats import flow_statistics, round_sig
from meteornet.data.generated.synthetic_flow import FlowSceneConfig, SyntheticFlow


class _Fixed(torch.utils.data.Dataset):
    def __init__(self, items):
        self.items = items

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


@pytest.mark.slow
def test_statistics_equal_a_brute_force_count(gen):
    pts = torch.rand(2, 300, 3, generator=gen)
    flow = torch.zeros(300, 3)
    flow[:100] = torch.tensor([0.5, 0.0, 0.0])
    oid = torch.full((2, 300), -1)
    oid[0, :100] = 0  # the reference frame (T - 2 = 0)
    item = {"points": pts, "flow": flow, "mask": torch.ones(300, dtype=torch.bool), "object_id": oid}
    s = flow_statistics(_Fixed([item]), (64, 16), nsample=(8, 4), num_scenes=1)
    x = pts[0:1].double()
    l1 = ops.gather(x, ops.farthest_point_sample(x, 64))
    d = torch.cdist(l1[0], l1[0]) + torch.eye(64) * 1e9
    assert abs(s.spacing[0] - float(d.min(1).values.median())) < 1e-9
    ball = torch.cdist(l1[0], x[0]).sort(1).values[:, 3]  # the 4th nearest input point (nsample 8 / 2)
    assert abs(s.ball[0] - float(ball.median())) < 1e-9
    assert abs(s.motion - 0.5 * 100 / 300) < 1e-9 and abs(s.static - 200 / 300) < 1e-9
    assert s.per_object[0] == 100 and s.radii() == [round_sig(b) for b in s.ball]


def test_preset_radii_follow_the_rule():
    """The quick flow preset's SA radii are the rule's values on its own scenes (within 10 %)."""
    from meteornet.config import resolve_config

    cfg = resolve_config(preset="flow-synthetic-quick")
    params = dict(cfg["data"]["params"])
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    ds = SyntheticFlow("train", 8, config=FlowSceneConfig(**params))
    s = flow_statistics(ds, cfg["model"]["npoints"], num_scenes=8)
    for want, got in zip(s.ball, cfg["model"]["sa_radius"]):
        assert abs(got - want) <= 0.1 * want, (cfg["model"]["sa_radius"], s.ball)
