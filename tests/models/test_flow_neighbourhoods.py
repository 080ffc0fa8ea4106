"""Neighbourhoods of the scene-flow networks on each generated preset's own data: counted at
every level, none empty, and the set-abstraction balls hold more than their own centre."""

import pytest
import torch

from meteornet import ops
from meteornet.config import as_run_config, resolve_config
from meteornet.data.registry import build_dataset
from meteornet.engine.build import build_model
from meteornet.nn import FlowEmbedding, MeteorModule, SetAbstraction, SetUpConv


def counts_per_layer(model, points):
    """Every grouping layer's neighbour counts in one forward pass (recomputed from the inputs
    each layer received, with the layer's own rule)."""
    seen = {}

    def hook(name):
        def fn(mod, args, kwargs, out):
            if isinstance(mod, SetAbstraction):
                xyz = args[0]
                seen[name] = ops.ball_query(out.xyz, xyz, mod.radius, mod.nsample).count
            elif isinstance(mod, MeteorModule):
                xyz, time = args[0], args[1]
                seen[name] = ops.spatiotemporal_ball_query(out.xyz, xyz, mod.radius, mod.nsample, query_time=out.time,
                                                           point_time=time).count
            elif isinstance(mod, SetUpConv):
                idx, mask = mod.neighbours(args[0], args[1])
                seen[name] = mask.sum(-1) if mask is not None else torch.full(idx.shape[:2], idx.shape[2])
            elif isinstance(mod, FlowEmbedding):
                seen[name] = torch.full(out.shape[:2], mod.neighbours(args[0], args[1]).shape[2])
        return fn

    handles = [m.register_forward_hook(hook(n), with_kwargs=True) for n, m in model.named_modules()
               if isinstance(m, (SetAbstraction, MeteorModule, SetUpConv, FlowEmbedding))]
    try:
        with torch.no_grad():
            model.eval()(points)
    finally:
        for h in handles:
            h.remove()
    return seen


@pytest.mark.parametrize("preset", ["flow-synthetic-quick", "flow-synthetic"])
@pytest.mark.parametrize("model", ["flownet3d", "meteornet_flow"])
def test_no_empty_neighbourhood_at_any_level(preset, model):
    frames = 2 if model == "flownet3d" else 3
    cfg = resolve_config(preset=preset, overrides=[f"model.name={model}", f"num_frames={frames}", "data.test_size=4",
                                                   "data.cache=none"])
    ds = build_dataset(cfg["data"], "test", frames)
    points = torch.stack([ds[i]["points"] for i in range(4)])
    net = build_model(as_run_config(cfg))
    seen = counts_per_layer(net, points)
    assert {"sa1", "sa2", "sa3", "sa4", "embed", "up3", "up2", "up1"} <= set(seen)
    for name, cnt in seen.items():
        assert int(cnt.min()) >= 1, f"{preset} {model}: {name} has empty neighbourhoods"
    for name in ("sa1", "sa2", "sa3"):
        layer = getattr(net, name)
        only_self = (seen[name] <= 1).double().mean().item()
        assert only_self <= 0.1, f"{name}: {100 * only_self:.0f} % of its centres group only themselves"
        assert seen[name].double().median() >= layer.nsample / 4, (name, seen[name].double().median())


def test_the_count_catches_radii_that_do_not_fit_the_data():
    """The former scenes (20 x 20 m, 512 points) with FlowNet3D's FlyingThings3D radii: SA3 and
    SA4 group only their own centre for most centres, as measured before the radius rule."""
    old = ["data.params.extent=20.0", "data.params.num_objects=[3,6]", "data.params.size_range=[0.5,3.0]",
           "data.params.parts=[1,1]", "data.params.ground_share=0.3", "data.params.terrain=0.0",
           "data.params.ego_speed=0.0", "data.params.ego_yaw=0.0", "model.sa_radius=[0.5,1.0,2.0,4.0]"]
    cfg = resolve_config(preset="flow-synthetic-quick", overrides=["model.name=flownet3d", "num_frames=2",
                                                                   "data.test_size=8", "data.cache=none", *old])
    ds = build_dataset(cfg["data"], "test", 2)
    seen = counts_per_layer(build_model(as_run_config(cfg)), torch.stack([ds[i]["points"] for i in range(8)]))
    assert (seen["sa3"] <= 1).double().mean() > 0.5 and (seen["sa4"] <= 1).all()
