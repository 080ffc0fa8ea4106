"""PSTConv (meteornet.nn.pst) and PSTNet against loops written from the definition; the released
networks' parameter counts and state-dict layout; invariances, errors, gradients."""

import pytest
import torch

from meteornet.models import count_parameters, create_model
from meteornet.models.pstnet import load_released_state_dict
from meteornet.nn.pst import PSTConv

from .test_p4d import POOL, tubes


def reference(conv: PSTConv, points, features):
    """Per anchor: every kernel frame's neighbours through the spatial convolution, pooled (zeros
    where the package's rules find none), concatenated frame by frame, BatchNorm (eval), ReLU,
    the temporal convolution."""
    out = []
    for cloud in tubes(conv, points, features):
        fs = []
        for rows in cloud:
            per_anchor = []
            for _, kernel in rows:
                parts = []
                for _, picked in kernel:
                    if not picked:
                        parts.append(torch.zeros(conv.mid_channels))
                        continue
                    hs = []
                    for d, f in picked:
                        h = conv.spatial_conv_d(d)
                        if conv.spatial_conv_f is not None:
                            g = conv.spatial_conv_f(f)
                            h = h + g if conv.aggregation == "addition" else h * g
                        hs.append(h)
                    parts.append(POOL[conv.spatial_pooling](torch.stack(hs)))
                x = torch.cat(parts)
                if conv.batch_norm is not None:
                    bn = conv.batch_norm
                    x = (x - bn.running_mean) / torch.sqrt(bn.running_var + bn.eps) * bn.weight + bn.bias
                per_anchor.append(conv.temporal(torch.relu(x)))
            fs.append(torch.stack(per_anchor))
        out.append(torch.stack(fs))
    return torch.stack(out)


CASES = [("original", "multiplication", "sum", (1, 0), "zeros"), ("original", "addition", "max", (0, 0), "replicate"),
         ("package", "multiplication", "sum", (1, 1), "zeros"), ("package", "addition", "avg", (1, 0), "replicate")]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(map(str, c)))
def test_pstconv_equals_the_loop_reference(case, gen):
    fidelity, aggregation, pooling, padding, mode = case
    conv = PSTConv(3, 8, 12, 0.35, 6, 3, spatial_stride=8, temporal_stride=2, temporal_padding=padding,
                   padding_mode=mode, aggregation=aggregation, spatial_pooling=pooling, bias=True,
                   fidelity=fidelity).eval()
    conv.batch_norm.running_mean.uniform_(-0.5, 0.5)
    conv.batch_norm.running_var.uniform_(0.5, 2.0)
    L = 6 if sum(padding) % 2 else 5
    pts = torch.rand(2, L, 48, 3, generator=gen) + torch.arange(L).reshape(1, L, 1, 1) * torch.tensor([0.2, 0.0, 0.0])
    feats = torch.randn(2, L, 48, 3, generator=gen)
    with torch.no_grad():
        got_xyz, got = conv(pts, feats)
        want = reference(conv, pts, feats)
    assert got.shape == (2, conv.output_frames(L), 6, 12)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_original_training_normalises_each_anchor_frame_on_its_own(gen):
    """The released loop calls BatchNorm once per anchor frame: each frame's batch its own
    statistics (so a frame shifted as a whole comes out the same), the package's all together."""
    pts = torch.rand(1, 5, 64, 3, generator=gen)
    feats = torch.randn(1, 5, 64, 2, generator=gen)
    shifted = feats.clone()
    shifted[:, 3:] += 5.0  # the later anchor frames' features far from the earlier ones'
    for fidelity, same in (("original", True), ("package", False)):
        torch.manual_seed(0)
        conv = PSTConv(2, 4, 4, 0.5, 8, 1, spatial_stride=4, aggregation="addition", fidelity=fidelity).train()
        conv.spatial_conv_d.weight.data.zero_()  # the features alone: a shift of them moves every row alike
        _, a = conv(pts, feats)
        _, b = conv(pts, shifted)
        assert torch.allclose(a[:, 3:], b[:, 3:], atol=1e-4) == same, fidelity


def released_pstnet_shapes(variant="msr", classes=20):
    """hehefan/Point-Spatio-Temporal-Convolution models/sequence_classification.py: per PSTConv
    (modules/pst_convolutions.py, bias=False, batch_norm=True) spatial_conv_f Conv2d(in, mid, 1) when
    in > 0, spatial_conv_d Conv2d(3, mid, 1), batch_norm BatchNorm1d(k mid), temporal Conv1d(k mid, out, 1);
    then fc Linear(2048, classes). MSRAction's conv3a has 284 middle channels, NTU's 384."""
    rows = [("conv1", 0, 45, 64, 1), ("conv2a", 64, 96, 128, 3), ("conv2b", 128, 192, 256, 3),
            ("conv3a", 256, 284 if variant == "msr" else 384, 512, 3), ("conv3b", 512, 768, 1024, 3),
            ("conv4", 1024, 1536, 2048, 1)]
    s = {}
    for name, c, mid, out, k in rows:
        if c:
            s[f"{name}.spatial_conv_f.weight"] = (mid, c, 1, 1)
        s[f"{name}.spatial_conv_d.weight"] = (mid, 3, 1, 1)
        s |= {f"{name}.batch_norm.weight": (k * mid,), f"{name}.batch_norm.bias": (k * mid,),
              f"{name}.batch_norm.running_mean": (k * mid,), f"{name}.batch_norm.running_var": (k * mid,),
              f"{name}.batch_norm.num_batches_tracked": (), f"{name}.temporal.weight": (out, k * mid, 1)}
    return s | {"fc.weight": (classes, 2048), "fc.bias": (classes,)}


@pytest.mark.parametrize("variant,frames,classes", [("msr", 16, 20), ("ntu", 23, 60)])
def test_parameter_counts_equal_the_released_networks(variant, frames, classes):
    m = create_model("pstnet_cls", variant=variant, num_frames=frames, num_classes=classes)
    shapes = released_pstnet_shapes(variant, classes)
    want = sum(torch.Size(v).numel() for k, v in shapes.items() if not k.endswith(("running_mean", "running_var", "tracked")))
    assert count_parameters(m) == want == {"msr": 8_258_897, "ntu": 8_520_957}[variant]


def test_a_released_state_dict_loads_into_every_parameter():
    m = create_model("pstnet_cls", num_frames=16)
    g = torch.Generator().manual_seed(0)
    released = {"module." + k: (torch.randn(s, generator=g) if s else torch.tensor(3))
                for k, s in released_pstnet_shapes().items()}
    load_released_state_dict(m, released)
    own = m.state_dict()
    assert torch.equal(own["conv2a.spatial_conv_f.weight"], released["module.conv2a.spatial_conv_f.weight"][:, :, 0, 0])
    assert torch.equal(own["conv4.temporal.weight"], released["module.conv4.temporal.weight"][:, :, 0])
    assert torch.equal(own["conv3a.batch_norm.running_var"], released["module.conv3a.batch_norm.running_var"])
    with pytest.raises(KeyError, match="missing"):
        load_released_state_dict(m, {k: v for k, v in released.items() if not k.endswith("fc.bias")})


def test_pstnet_invariances_gradients_and_errors(gen):
    # in training mode: BatchNorm normalises each layer's batch, without which (fresh running
    # statistics) the released multiplications shrink the features 40-fold per layer at this init
    m = create_model("pstnet_cls", num_frames=8, width=0.0625, nsample=4, num_classes=5).train()
    pts = torch.rand(2, 8, 64, 3, generator=gen) * 3
    perm = torch.randperm(64, generator=gen)
    with torch.no_grad():
        out = m(pts)
        assert out.shape == (2, 5)
        torch.testing.assert_close(m(pts[:, :, perm]), out, rtol=1e-5, atol=1e-5)
        assert not torch.allclose(m(pts.flip(1)), out, atol=1e-3)
        assert not torch.allclose(out[0], out[1], atol=1e-3)
    m(pts).logsumexp(-1).sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    with pytest.raises(ValueError, match=r"PSTConv: 7 frames \+ padding \[1, 0\] do not tile"):
        create_model("pstnet_cls", num_frames=7)
    with pytest.raises(ValueError, match="variant must be one of"):
        create_model("pstnet_cls", variant="kinetics")
