import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from meteornet import ops
from meteornet.nn import (
    FeaturePropagation,
    MeteorModule,
    SetAbstraction,
    SharedMLP,
    flatten_frames,
    unflatten_frames,
)


def cloud(gen, B, N, dtype=torch.float32):
    return torch.rand(B, N, 3, generator=gen, dtype=torch.float64).to(dtype)


def copy_sa_into_meteor(sa: SetAbstraction, meteor: MeteorModule) -> None:
    """Same weights: Meteor's first layer sees [dx, dt, f]; SA's [dx, f]."""
    sd = sa.state_dict()
    w = sd["mlp.layers.0.weight"]
    sd["mlp.layers.0.weight"] = torch.cat([w[:, :3], torch.randn(w.shape[0], 1), w[:, 3:]], dim=1)
    meteor.load_state_dict(sd)


@pytest.mark.parametrize("train", [False, True])
def test_meteor_with_one_frame_is_set_abstraction(train, gen):
    """Paper Sec. 6: with one frame MeteorNet reduces to PointNet++."""
    xyz = cloud(gen, 2, 300)
    feats = torch.randn(2, 300, 5, generator=gen)
    sa = SetAbstraction(40, 0.3, 16, 5, (16, 32))
    meteor = MeteorModule(40, [0.3], 16, 5, (16, 32))
    copy_sa_into_meteor(sa, meteor)
    sa.train(train)
    meteor.train(train)
    a = sa(xyz, feats)
    b = meteor(xyz, torch.zeros(2, 300, dtype=torch.long), feats)
    assert torch.equal(a.idx, b.idx) and torch.equal(a.xyz, b.xyz)
    assert torch.allclose(a.features, b.features, atol=1e-5)


def test_meteor_matches_a_hand_written_neighbourhood(gen):
    """h_i = max_j mlp(x_j - x_i, t_j - t_i, f_j) over the direct-grouping neighbourhood."""
    xyz = cloud(gen, 1, 200)
    time = torch.randint(0, 3, (1, 200), generator=gen)
    feats = torch.randn(1, 200, 4, generator=gen)
    for variant in ("ind", "rel"):
        m = MeteorModule(10, [0.2, 0.25, 0.3], 8, 4, (8, 16), variant=variant).eval()
        out = m(xyz, time, feats)
        for c in range(10):
            i = int(out.idx[0, c])
            d = ((xyz[0] - xyz[0, i]) ** 2).sum(-1)
            dt = (time[0] - time[0, i]).abs()
            r = torch.tensor([0.2, 0.25, 0.3])
            inside = torch.nonzero(d < r[dt.clamp(max=2)] ** 2).flatten()
            inside = inside[torch.argsort(d[inside], stable=True)][:8]
            rows = [xyz[0, inside] - xyz[0, i], (time[0, inside] - time[0, i]).float().unsqueeze(-1), feats[0, inside]]
            if variant == "rel":
                rows.append(feats[0, i].expand(len(inside), -1))
            want = m.mlp(torch.cat(rows, -1)).max(0).values
            assert torch.allclose(out.features[0, c], want, atol=1e-5)


def test_meteor_absolute_time_option(gen):
    xyz = cloud(gen, 1, 100)
    time = torch.randint(1, 3, (1, 100), generator=gen)
    rel = MeteorModule(10, [0.3, 0.3, 0.3], 8, 0, (8,)).eval()
    ab = MeteorModule(10, [0.3, 0.3, 0.3], 8, 0, (8,), time_encoding="absolute").eval()
    ab.load_state_dict(rel.state_dict())
    assert not torch.allclose(rel(xyz, time).features, ab(xyz, time).features)


def test_chained_with_zero_flow_equals_direct(gen):
    T, n = 3, 100
    xyz = cloud(gen, 2, T * n)
    time = torch.arange(T).repeat_interleave(n).expand(2, -1)
    positions = xyz.unsqueeze(2).expand(-1, -1, T, -1)  # every point stays put in every frame
    direct = MeteorModule(20, [0.2, 0.3, 0.4], 16, 0, (8, 16)).eval()
    chained = MeteorModule(20, [0.2, 0.3, 0.4], 16, 0, (8, 16), grouping="chained").eval()
    chained.load_state_dict(direct.state_dict())
    a = direct(xyz, time)
    b = chained(xyz, time, positions=positions)
    assert torch.equal(a.features, b.features)
    assert b.positions.shape == (2, 20, T, 3)


def test_chained_follows_the_flow(gen):
    """A centre whose estimated position in frame 1 is moved far away finds no frame-1
    neighbours there."""
    n = 50
    xyz = torch.cat([cloud(gen, 1, n), cloud(gen, 1, n)], 1)
    time = torch.arange(2).repeat_interleave(n).unsqueeze(0)
    pos = xyz.unsqueeze(2).repeat(1, 1, 2, 1)
    pos[:, :n, 1] += 10.0  # frame-0 points are estimated far away in frame 1
    q = pos[:, :n]
    nb = ops.spatiotemporal_ball_query(q, xyz, 0.5, 64, query_time=time[:, :n], point_time=time)
    t_nb = ops.gather(time, nb.idx)
    assert not (t_nb[nb.mask] == 1).any()


def test_gradients_and_gradcheck(gen):
    xyz = cloud(gen, 1, 40, torch.float64)
    time = torch.randint(0, 2, (1, 40), generator=gen)
    feats = torch.randn(1, 40, 3, generator=gen, dtype=torch.float64)
    m = MeteorModule(6, [0.4, 0.5], 8, 3, (4, 5), variant="rel").double().eval()
    f = lambda x, v: m(x, time, v).features  # noqa: E731
    assert torch.autograd.gradcheck(f, (xyz.requires_grad_(), feats.requires_grad_()))
    m.train()
    m(xyz, time, feats).features.sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_group_all_and_lengths(gen):
    xyz = cloud(gen, 2, 30)
    feats = torch.randn(2, 30, 4, generator=gen)
    lengths = torch.tensor([30, 10])
    m = MeteorModule(None, None, None, 4, (8,)).eval()
    time = torch.zeros(2, 30, dtype=torch.long)
    full = m(xyz, time, feats, lengths=lengths).features
    cut = m(xyz[1:, :10], time[1:, :10], feats[1:, :10]).features
    assert full.shape == (2, 1, 8) and torch.allclose(full[1], cut[0])
    # padded points never become centres or neighbours
    sa = SetAbstraction(5, 0.5, 8, 4, (8,))
    out = sa(xyz, feats, lengths=lengths)
    assert (out.idx[1] < 10).all()


def test_feature_propagation(gen):
    fine, coarse = cloud(gen, 2, 50), cloud(gen, 2, 10)
    fc = torch.randn(2, 10, 6, generator=gen)
    skip = torch.randn(2, 50, 2, generator=gen)
    fp = FeaturePropagation(8, (16,)).eval()
    out = fp(fine, coarse, skip, fc)
    want = fp.mlp(torch.cat([ops.idw_interpolate(fine, coarse, fc, 3), skip], -1))
    assert torch.allclose(out, want)
    assert fp(fine, coarse[:, :1], skip, fc[:, :1]).shape == (2, 50, 16)  # one coarse point: broadcast


def test_flatten_roundtrip(gen):
    pts = torch.rand(2, 3, 20, 3, generator=gen)
    lengths = torch.tensor([[20, 5, 12], [1, 20, 20]])
    flat = flatten_frames(pts, lengths=lengths)
    assert flat.lengths.tolist() == [37, 41]
    valid_xyz = torch.cat([pts[0, 0], pts[0, 1, :5], pts[0, 2, :12]])
    assert torch.equal(flat.xyz[0, :37], valid_xyz)
    assert flat.time[0, :37].tolist() == [0] * 20 + [1] * 5 + [2] * 12
    back = unflatten_frames(flat.xyz, flat, 3, 20)
    mask = torch.arange(20).view(1, 1, 20) < lengths.unsqueeze(-1)
    assert torch.equal(back[mask], pts[mask]) and (back[~mask] == 0).all()


def test_bad_inputs(gen):
    xyz = cloud(gen, 1, 20)
    t = torch.zeros(1, 20, dtype=torch.long)
    with pytest.raises(ValueError, match="radius must be positive and non-decreasing"):
        MeteorModule(4, [0.3, 0.2], 8, 0, (8,))
    with pytest.raises(ValueError, match="variant must be 'ind' or 'rel'"):
        MeteorModule(4, [0.3], 8, 0, (8,), variant="both")
    with pytest.raises(ValueError, match="grouping must be"):
        MeteorModule(4, [0.3], 8, 0, (8,), grouping="knn")
    m = MeteorModule(4, [0.3], 8, 2, (8,))
    with pytest.raises(ValueError, match="built for 2 feature channels, got 0"):
        m(xyz, t)
    with pytest.raises(ValueError, match="npoint=30 exceeds the 20 points"):
        MeteorModule(30, [0.3], 8, 0, (8,))(xyz, t)
    with pytest.raises(ValueError, match=r"time must have shape \(1, 20\)"):
        MeteorModule(4, [0.3], 8, 0, (8,))(xyz, t[:, :5])
    with pytest.raises(ValueError, match="needs positions"):
        MeteorModule(4, [0.3], 8, 0, (8,), grouping="chained")(xyz, t)
    with pytest.raises(ValueError, match="SharedMLP expects 3 input channels"):
        SharedMLP(3, (4,))(torch.rand(2, 5))


@pytest.mark.parametrize("variant", ["ind", "rel"])
@pytest.mark.parametrize("train", [False, True])
def test_first_layer_by_parts_equals_the_concatenated_mlp(variant, train, gen):
    """grouped_mlp projects per-point features before gathering them: same function."""
    xyz = cloud(gen, 2, 300, torch.float64)
    time = torch.randint(0, 3, (2, 300), generator=gen)
    feats = torch.randn(2, 300, 6, generator=gen, dtype=torch.float64)
    m = MeteorModule(40, [0.2, 0.3, 0.4], 16, 6, (16, 32), variant=variant).double().train(train)
    outs, grads = [], []
    for split in (True, False):
        m.split_first = split
        f = feats.clone().requires_grad_()
        out = m(xyz, time, f).features
        out.square().sum().backward()
        outs.append(out.detach())
        grads.append([f.grad] + [p.grad.clone() for p in m.parameters()])
        m.zero_grad()
    assert torch.allclose(outs[0], outs[1], atol=1e-10)
    assert all(torch.allclose(a, b, atol=1e-9) for a, b in zip(*grads))
    sa = SetAbstraction(40, 0.3, 16, 6, (16, 32)).double().train(train)
    with torch.no_grad():
        a = sa(xyz, feats).features
        sa.split_first = False
        b = sa(xyz, feats).features
    assert torch.allclose(a, b, atol=1e-10)


@pytest.mark.parametrize("train", [False, True])
def test_feature_propagation_by_parts(train, gen):
    fine, coarse = cloud(gen, 2, 200, torch.float64), cloud(gen, 2, 30, torch.float64)
    fc = torch.randn(2, 30, 16, generator=gen, dtype=torch.float64)
    skip = torch.randn(2, 200, 5, generator=gen, dtype=torch.float64)
    fp = FeaturePropagation(21, (16, 8)).double().train(train)
    with torch.no_grad():
        a = fp(fine, coarse, skip, fc)
        fp.split_first = False
        b = fp(fine, coarse, skip, fc)
    assert torch.allclose(a, b, atol=1e-10)


@pytest.mark.parametrize("name", ["meteornet_seg_s", "flownet3d"])
def test_fold_batchnorm_gives_eager_output_and_leaves_the_network_alone(name, gen):
    """The inference copy that export traces: the same outputs, no BatchNorm
    left, and the network it was made from unchanged, in its own mode."""
    from meteornet.deploy import example_inputs
    from meteornet.models import create_model
    from meteornet.nn.mlp import fold_batchnorm

    torch.manual_seed(0)
    kw = dict(num_frames=2, num_classes=4, npoints=(64, 16), radius_scale=(1.0, 2.0), mlps=((8, 16), (16, 16)),
              fp_mlps=((16,), (16,))) if name == "meteornet_seg_s" else dict(npoints=(64, 32, 16, 8), nsample=8)
    m = create_model(name, **kw).double().train()
    for mod in m.modules():
        if isinstance(mod, torch.nn.BatchNorm1d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.2, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
            mod.bias.data.uniform_(-0.5, 0.5)
    before = {k: v.clone() for k, v in m.state_dict().items()}
    f = fold_batchnorm(m)
    assert m.training and not f.training
    assert not any(isinstance(mod, torch.nn.BatchNorm1d) for mod in f.modules())
    assert any(isinstance(mod, torch.nn.BatchNorm1d) for mod in m.modules())
    assert all(torch.equal(before[k], v) for k, v in m.state_dict().items())
    m.eval()

    def run(net, x):
        x = dict(x)
        pts, feats = x.pop("points"), x.pop("features", None)
        with torch.no_grad():
            return net(pts, feats, **x) if feats is not None else net(pts, **x)

    x = {k: v.double() for k, v in example_inputs(m, 100, seed=7).items()}
    torch.testing.assert_close(run(f, x), run(m, x), rtol=0, atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.booleans(), min_size=1, max_size=40), min_size=1, max_size=4).filter(
    lambda rows: len({len(r) for r in rows}) == 1))
def test_valid_first_is_the_stable_partition_a_stable_sort_gives(rows):
    """``valid_first`` (cumulative sums and a scatter, which ONNX can express) orders each row as a
    stable sort of ``~valid`` does: the valid entries first, both parts in their own order."""
    from meteornet.nn.sequence import valid_first

    valid = torch.tensor(rows)
    want = torch.sort((~valid).to(torch.int8), dim=1, stable=True).indices
    assert torch.equal(valid_first(valid), want)
