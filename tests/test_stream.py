"""Streaming inference equals the network run on every full window."""

import numpy as np
import pytest
import torch

from meteornet.models import create_model
from meteornet.stream import Stream


def _sequence(frames, n, channels=0, seed=0):
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(n, 3, generator=g) * 6
    pts = [base + 0.1 * t + 0.02 * torch.randn(n, 3, generator=g) for t in range(frames)]
    feats = [torch.rand(n, channels, generator=g) for _ in range(frames)] if channels else None
    flow = [0.05 * torch.randn(n, 3, generator=g) for _ in range(frames)]
    return pts, feats, flow


def _full(model, pts, feats, flow, chained):
    kw = {"backward_flow": torch.stack(flow).unsqueeze(0)} if chained else {}
    with torch.no_grad():
        x = torch.stack(pts).unsqueeze(0)
        return (model(x, torch.stack(feats).unsqueeze(0), **kw) if feats else model(x, **kw))[0]


SMALL_FLOW = dict(npoints=(128, 64, 16, 8), width=0.25)
CASES = {
    "meteornet_flow_direct": ("meteornet_flow", dict(num_frames=3, in_channels=3, **SMALL_FLOW), 3, True),
    "meteornet_flow_chained": ("meteornet_flow", dict(num_frames=3, in_channels=0, grouping="chained", **SMALL_FLOW), 0, True),
    "flownet3d": ("flownet3d", dict(in_channels=0, npoints=(128, 64, 16, 8), width=0.25), 0, True),
    "meteornet_seg_s": ("meteornet_seg_s", dict(num_frames=3, num_classes=4, in_channels=0, npoints=(256, 64, 16, 8)), 0, False),
    "meteornet_cls": ("meteornet_cls", dict(num_frames=2, num_classes=5), 0, False),
}


@pytest.mark.slow
@pytest.mark.parametrize("key", list(CASES))
def test_every_window_of_a_20_frame_stream_equals_recomputation(key):
    name, kw, C, reuses = CASES[key]
    torch.manual_seed(0)
    model = create_model(name, **kw).eval()
    T = getattr(model, "num_frames", 2)
    chained = kw.get("grouping") == "chained"
    pts, feats, flow = _sequence(20, 200 if name != "meteornet_cls" else 520, C)
    s = Stream(model)
    assert s.reuses is reuses and ("once per frame" in s.rule) is reuses
    for i in range(20):
        got = s.push(pts[i], features=feats[i] if C else None, backward_flow=flow[i] if chained else None, timestamp=0.1 * i)
        if i < T - 1:
            assert got is None
            continue
        lo = i - T + 1
        want = _full(model, pts[lo:i + 1], feats[lo:i + 1] if C else None, flow[lo:i + 1], chained)
        assert got.frame == i and got.timestamp == pytest.approx(0.1 * i)
        torch.testing.assert_close(got.output, want, rtol=1e-5, atol=1e-5)
        if got.labels is not None:
            assert torch.equal(got.labels, want[-1].argmax(-1))


def test_features_in_the_last_columns_and_numpy_frames():
    model = create_model("meteornet_flow", num_frames=2, in_channels=3, **SMALL_FLOW).eval()
    pts, feats, _ = _sequence(3, 150, 3)
    a, b = Stream(model), Stream(model)
    for p, f in zip(pts, feats):
        ra = a.push(p, features=f)
        rb = b.push(np.concatenate([p.numpy(), f.numpy()], axis=1))
    torch.testing.assert_close(ra.output, rb.output)


def test_bad_frames_are_named():
    model = create_model("meteornet_flow", num_frames=2, in_channels=0, **SMALL_FLOW).eval()
    s = Stream(model)
    s.push(torch.rand(150, 3))
    with pytest.raises(ValueError, match="frame 1 has 149 points, the previous frame 150"):
        s.push(torch.rand(149, 3))
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\)"):
        s.push(torch.rand(150))
    bad = torch.rand(150, 3)
    bad[3, 0] = float("nan")
    with pytest.raises(ValueError, match="points contains NaN or inf"):
        s.push(bad)
    chained = Stream(create_model("meteornet_flow", num_frames=2, in_channels=0, grouping="chained", **SMALL_FLOW).eval())
    with pytest.raises(ValueError, match="chained-flow grouping needs the backward_flow"):
        chained.push(torch.rand(150, 3))
    with pytest.raises(ValueError, match="mode must be one of exact"):
        Stream(model, mode="fast")
