"""``fidelity="original"``: exactly the authors' released TensorFlow networks (xingyul/meteornet).

Two properties: every layer has the parameter count of the released graph's layer (counted
here from the released code's layer definitions, as TensorFlow counts trainable variables:
conv / fc weights and biases, BatchNorm's gamma and beta), and in eval mode the released
network's outputs equal the package's network set to the same rules (``time_encoding=
"absolute"``, ``mode="first"``, ``fps_start="first"``, ``head="flatten"``) after the weight
mapping: the two time columns of layer 1 summed, each bias and the epsilon folded into the
BatchNorm statistics, the skip feature's frame offset folded into the last decoder layer's."""

import pytest
import torch

from meteornet import ops
from meteornet.models import count_parameters, create_model
from meteornet.nn.mlp import SharedMLP


def tf_mlp(c_in: int, widths, bn: bool = True) -> list[int]:
    """Trainable variables of ``tf_util.conv2d`` / ``fully_connected`` layers in turn:
    weights c_in x w, biases w, and BatchNorm's beta and gamma (2 w) where ``bn``."""
    counts = []
    for w in widths:
        counts.append(c_in * w + w + (2 * w if bn else 0))
        c_in = w
    return counts


def released_cls(T: int = 8, classes: int = 20) -> dict[str, int]:
    """action_cls/model_cls_direct.py: l0_points = [point_cloud[:, :, 3:], l0_time] (xyz only:
    the time alone); a Meteor module's input is [grouped_xyz (3), grouped_time (1), points]."""
    return {
        "layer1": sum(tf_mlp(3 + 1 + 1, [32, 32, 64])),
        "layer2": sum(tf_mlp(3 + 1 + 64, [64, 64, 128])),
        "layer3": sum(tf_mlp(3 + 1 + 128, [128, 128, 256])),
        "layer4 (built, never used)": sum(tf_mlp(3 + 256, [256, 512, 1024])),  # pointnet_sa_module group_all
        "fc1": sum(tf_mlp(128 * 256, [512])),  # the flatten of l3_points, bn=True
        "fc3": sum(tf_mlp(512, [classes], bn=False)),
    }


SEG_MLPS = {"s": ([32, 32, 64], [64, 64, 128], [128, 128, 256], [256, 256, 512]),
            "m": ([32, 32, 128], [64, 64, 256], [128, 128, 512], [256, 256, 1024]),
            "l": ([32, 64, 128], [64, 128, 256], [128, 256, 512], [256, 512, 1024])}


def released_seg(size: str = "m", classes: int = 12) -> dict[str, int]:
    """semantic_seg_synthia/models/model_part_seg_meteor_direct.py (its mlps are seg-m's; s and l
    are the paper's other widths on the same graph): l0_points = [rgb (3), l0_time]."""
    mlps = SEG_MLPS[size]
    c0, counts, c = 3 + 1, {}, 3 + 1
    widths = []
    for i, mlp in enumerate(mlps):
        counts[f"layer{i + 1}"] = sum(tf_mlp(3 + 1 + c, mlp))
        c = mlp[-1]
        widths.append(c)
    fp = ([256, 256], [256, 256], [256, 128], [128, 128])
    skips = [widths[2], widths[1], widths[0], c0]
    c = widths[3]
    for i, (mlp, skip) in enumerate(zip(fp, skips)):
        counts[f"fa_layer{i + 1}"] = sum(tf_mlp(c + skip, mlp))
        c = mlp[-1]
    counts["fc2"] = sum(tf_mlp(c, [classes], bn=False))  # conv1d, activation_fn=None, no BN
    return counts


def test_the_released_graph_counts_are_the_known_totals():
    assert sum(released_cls().values()) == 17_604_660
    assert sum(released_seg("m").values()) == 1_444_172


def test_every_layer_of_the_original_cls_has_the_released_count():
    m = create_model("meteornet_cls", num_frames=8, fidelity="original")
    want = released_cls()
    ours = {"layer1": m.layers[0], "layer2": m.layers[1], "layer3": m.layers[2]}
    for name, module in ours.items():
        assert count_parameters(module) == want[name], name
    assert count_parameters(m.head.net[:2]) == want["fc1"]  # fc1 + its BatchNorm
    assert count_parameters(m.head.net[4]) == want["fc3"]
    assert m.pool is None
    # the released graph also builds a layer 4 its forward never uses; the package does not
    assert count_parameters(m) == sum(want.values()) - want["layer4 (built, never used)"] == 16_877_620


@pytest.mark.parametrize("size", ["s", "m", "l"])
def test_every_layer_of_the_original_seg_has_the_released_count(size):
    m = create_model(f"meteornet_seg_{size}", fidelity="original")
    want = released_seg(size)
    for i in range(4):
        assert count_parameters(m.layers[i]) == want[f"layer{i + 1}"], i
        assert count_parameters(m.decoder.fps[i]) == want[f"fa_layer{i + 1}"], i
    assert count_parameters(m.decoder.classifier) == want["fc2"]
    assert count_parameters(m) == sum(want.values())
    assert isinstance(m.decoder.dropout, torch.nn.Identity)  # no dropout before the released classifier


def test_the_package_networks_keep_their_counts():
    assert count_parameters(create_model("meteornet_seg_m")) == 1_439_596
    assert count_parameters(create_model("meteornet_cls", num_frames=8, head="flatten")) == 16_876_180


def test_options_the_released_network_does_not_have_are_refused():
    with pytest.raises(ValueError, match="fidelity='original' builds the released network, whose time_encoding is "
                                         "'absolute'; leave time_encoding unset"):
        create_model("meteornet_seg_m", fidelity="original", time_encoding="relative")
    with pytest.raises(ValueError, match="whose head is 'flatten'"):
        create_model("meteornet_cls", fidelity="original", head="global")
    with pytest.raises(ValueError, match="whose dropout is 0.0"):
        create_model("meteornet_seg_s", fidelity="original", dropout=0.5)
    with pytest.raises(ValueError, match="fidelity must be 'package' or 'original', got 'paper'"):
        create_model("meteornet_cls", fidelity="paper")
    # the same values are fine, and the package's choices stay free
    create_model("meteornet_cls", fidelity="original", head="flatten", mode="first", npoints=(64, 32, 16))
    create_model("meteornet_seg_s", time_encoding="absolute", dropout=0.2, npoints=(64, 32, 16, 8))


# ----------------------------------------------------------------------------- the weight mapping


def _randomise(model: torch.nn.Module, gen: torch.Generator) -> None:
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=p.dtype) * 0.3)
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm1d):
                mod.running_mean.copy_(torch.randn(mod.num_features, generator=gen, dtype=mod.running_mean.dtype) * 0.2)
                mod.running_var.copy_(torch.rand(mod.num_features, generator=gen, dtype=mod.running_var.dtype) + 0.5)


def _map_mlp(src: torch.nn.Sequential, dst: torch.nn.Sequential, merge: tuple[int, int] | None = None,
             shift: tuple[int, float] | None = None) -> None:
    """The released layers ``src`` (Linear with bias -> BN eps 1e-3 -> ReLU, ...) onto the
    package's ``dst`` (Linear without bias -> BN eps 1e-5 -> ReLU, ...): the same function in
    eval mode. ``merge=(a, b)``: the first layer's input column b is the same value as column a
    (the duplicated time): its weights add to a's. ``shift=(col, c)``: the package's input column
    ``col`` is the released one minus ``c`` (the skip's t - (T - 1)): c times its weights fold
    into the first BatchNorm's mean."""
    s, d = list(src), list(dst)
    first = True
    with torch.no_grad():
        i = j = 0
        while i < len(s):
            lin_s, lin_d = s[i], d[j]
            W = lin_s.weight.clone()
            extra = torch.zeros(W.shape[0], dtype=W.dtype)
            if first and merge is not None:
                a, b = merge
                W[:, a] += W[:, b]
                W = torch.cat([W[:, :b], W[:, b + 1:]], dim=1)
            if first and shift is not None:
                col, c = shift
                extra = W[:, col] * c
            lin_d.weight.copy_(W)
            bias = lin_s.bias if lin_s.bias is not None else torch.zeros_like(extra)
            i, j = i + 1, j + 1
            if i < len(s) and isinstance(s[i], torch.nn.BatchNorm1d):
                bs, bd = s[i], d[j]
                bd.weight.copy_(bs.weight)
                bd.bias.copy_(bs.bias)
                bd.running_mean.copy_(bs.running_mean - bias - extra)
                bd.running_var.copy_(bs.running_var + bs.eps - bd.eps)
                i, j = i + 1, j + 1
            else:
                assert not extra.any()
                if lin_d.bias is not None:
                    lin_d.bias.copy_(bias)
            while i < len(s) and not isinstance(s[i], torch.nn.Linear):  # ReLU / Dropout / Identity
                i, j = i + 1, j + 1
            first = False


def _mlp(m: SharedMLP) -> torch.nn.Sequential:
    return m.layers


@pytest.mark.parametrize("size", ["s", "m"])
@pytest.mark.parametrize("grouping", ["direct", "chained"])
def test_original_seg_equals_the_package_network_after_the_mapping(size, grouping):
    gen = torch.Generator().manual_seed(3)
    small = {"npoints": (96, 48, 24, 12), "num_frames": 3, "grouping": grouping}
    O = create_model(f"meteornet_seg_{size}", fidelity="original", **small).double()
    P = create_model(f"meteornet_seg_{size}", time_encoding="absolute", mode="first", fps_start="first", **small).double()
    _randomise(O, gen)
    T, C = 3, 3
    for lo, lp in zip(O.layers, P.layers):
        merge = (3, 3 + 1 + C) if lo is O.layers[0] else None  # [dx, t, rgb, t] -> [dx, t, rgb]
        _map_mlp(_mlp(lo.mlp), _mlp(lp.mlp), merge=merge)
    for k, (fo, fp) in enumerate(zip(O.decoder.fps, P.decoder.fps)):
        last = k == len(O.decoder.fps) - 1
        # the last skip: the released t against the package's t - (T - 1)
        _map_mlp(_mlp(fo.mlp), _mlp(fp.mlp), shift=(fo.in_channels - 1, T - 1) if last else None)
    with torch.no_grad():
        P.decoder.classifier.weight.copy_(O.decoder.classifier.weight)
        P.decoder.classifier.bias.copy_(O.decoder.classifier.bias)
    O.eval(), P.eval()
    x = torch.rand(2, T, 200, 3, generator=gen, dtype=torch.float64) * 4
    f = torch.rand(2, T, 200, C, generator=gen, dtype=torch.float64)
    kw, kw_flipped = {}, {}
    if grouping == "chained":
        bf = torch.randn(2, T, 200, 3, generator=gen, dtype=torch.float64) * 0.1
        kw = {"backward_flow": bf}
        pos = ops.chain_flow(x, bf)  # (B, T, N, T, 3): every point in every frame
        kw_flipped = {"positions": pos.flip(1).flip(3)}
    with torch.no_grad():
        got = O(x, f, **kw)
        # the released loader's order is newest first: the package network on the turned frames
        want = P(x.flip(1), f.flip(1), **kw_flipped).flip(1)
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-9)
    assert got.abs().max() > 1e-3  # a real signal, not zeros


@pytest.mark.parametrize("T", [2, 4])
def test_original_cls_equals_the_package_network_after_the_mapping(T):
    gen = torch.Generator().manual_seed(5)
    small = {"npoints": (64, 32, 16), "num_frames": T}
    O = create_model("meteornet_cls", fidelity="original", **small).double()
    P = create_model("meteornet_cls", head="flatten", time_encoding="absolute", mode="first", fps_start="first",
                     **small).double()
    _randomise(O, gen)
    for lo, lp in zip(O.layers, P.layers):
        _map_mlp(_mlp(lo.mlp), _mlp(lp.mlp), merge=(3, 4) if lo is O.layers[0] else None)  # [dx, t, t] -> [dx, t]
    _map_mlp(O.head.net, P.head.net)
    O.eval(), P.eval()
    x = torch.rand(3, T, 150, 3, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        got, want = O(x), P(x)
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-9)
    assert got.abs().max() > 1e-3


def test_original_seg_keeps_the_package_frame_convention():
    """The original network turns the frames round inside (the released newest-first order);
    outside it takes and returns frames oldest first like every network here, ragged frames
    included."""
    gen = torch.Generator().manual_seed(0)
    m = create_model("meteornet_seg_s", fidelity="original", npoints=(64, 32, 16, 8)).eval()
    x = torch.rand(1, 3, 120, 3, generator=gen) * 3
    f = torch.rand(1, 3, 120, 3, generator=gen)
    lengths = torch.tensor([[120, 90, 100]])
    with torch.no_grad():
        out = m(x, f, lengths)
        again = m(torch.cat([x, x[:, :, :5]], 2), torch.cat([f, f[:, :, :5]], 2), lengths)  # more padding
    assert out.shape == (1, 3, 120, 12)
    assert (out[0, 1, 90:] == 0).all() and (out[0, 2, 100:] == 0).all()  # padded points of the input's own frames
    torch.testing.assert_close(again[:, :, :120], out)
