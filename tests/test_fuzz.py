"""Careless inputs to every public op and network: each call ends in a result of the right
shape (finite where its inputs are) or in a ``ValueError`` / ``TypeError`` that names the
argument at fault; never a crash, a hang, NaN output or a PyTorch-internal message.

The cases are a fixed matrix (every op x every kind of bad input x both CPU backends), so
the suite is bounded and deterministic; ``test_random_shapes_*`` adds hypothesis-drawn
shapes and lengths on top."""

from __future__ import annotations

import math
import re

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from meteornet import ops
from meteornet.models import create_model

B, N, M = 2, 12, 5

#: outcome counts of the matrix, printed by the last test (for the record of what was tried)
OUTCOMES = {"result": 0, "named error": 0}

# the matrix's tests and the count of their outcomes run in one worker process (OUTCOMES is that
# process's): without the group, pytest-xdist may run the count where none of the matrix ran
pytestmark = pytest.mark.xdist_group("fuzz-matrix")


def cloud(n=N, b=B, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g, dtype=torch.float64).to(dtype)


def _finite(x) -> bool:
    if isinstance(x, torch.Tensor):
        return not x.is_floating_point() or bool(torch.isfinite(x).all())
    if isinstance(x, tuple):
        return all(_finite(v) for v in x)
    return True


def _check(call, names: tuple[str, ...], finite_inputs: bool):
    """Run ``call``; a result must be finite when the inputs were, an error must be a
    ValueError / TypeError naming one of ``names``."""
    try:
        out = call()
    except (ValueError, TypeError) as e:
        msg = str(e)
        # the name as a word of its own (``k=0`` names k, ``check`` does not; ``point_lengths`` names lengths)
        assert any(re.search(rf"(?<![A-Za-z]){re.escape(n)}(?![A-Za-z])", msg) for n in names), \
            f"error does not name its argument ({names}): {type(e).__name__}: {msg}"
        assert "Traceback" not in msg
        OUTCOMES["named error"] += 1
        return None
    if finite_inputs:
        assert _finite(out), "a result with NaN or inf from finite inputs"
    OUTCOMES["result"] += 1
    return out


def _bad_clouds():
    """(label, points, lengths, finite?) variants of one (B, N, 3) cloud."""
    p = cloud()
    nan, inf = p.clone(), p.clone()
    nan[0, 3, 1] = math.nan
    inf[1, 0, 2] = math.inf
    yield "nan", nan, None, False
    yield "inf", inf, None, False
    yield "no points", cloud(0), None, True
    yield "one point", cloud(1), None, True
    yield "duplicates", p[:, :1].expand(B, N, 3).contiguous(), None, True
    yield "float64", p.double(), None, True
    yield "float16", p.half(), None, True
    yield "bfloat16", p.bfloat16(), None, True
    yield "non-contiguous", p.transpose(1, 2).contiguous().transpose(1, 2), None, True
    yield "batch 0", cloud(b=0), None, True
    yield "lengths 0", p, torch.tensor([N, 0]), True
    yield "lengths above N", p, torch.tensor([N, N + 3]), True
    yield "lengths negative", p, torch.tensor([-1, N]), True
    yield "lengths float", p, torch.tensor([3.0, 4.0]), True
    yield "integer points", (p * 10).long(), None, True
    yield "2-D points", p[0], None, True
    yield "4 coordinates", torch.rand(B, N, 4), None, True
    yield "a list", p.tolist(), None, True


BAD = list(_bad_clouds())
BACKENDS = ["numba", "torch"]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("label,pts,lengths,finite", BAD, ids=[b[0] for b in BAD])
def test_fps(label, pts, lengths, finite, backend):
    for npoint in (1, 4, N + 1, 0, -2):
        _check(lambda: ops.farthest_point_sample(pts, npoint, lengths=lengths, backend=backend),
               ("xyz", "npoint", "lengths"), finite)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("label,pts,lengths,finite", BAD, ids=[b[0] for b in BAD])
def test_ball_query(label, pts, lengths, finite, backend):
    q = cloud(M, seed=1)
    for radius, nsample in ((0.5, 4), (0.5, N + 5), (0.0, 4), (-1.0, 4), (math.nan, 4), (0.5, 0)):
        _check(lambda: ops.ball_query(q, pts, radius, nsample, point_lengths=lengths, backend=backend),
               ("query", "points", "radius", "nsample", "lengths"), finite)
        _check(lambda: ops.ball_query(pts, q, radius, nsample, query_lengths=lengths, backend=backend),
               ("query", "points", "radius", "nsample", "lengths"), finite)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("label,pts,lengths,finite", BAD, ids=[b[0] for b in BAD])
def test_spatiotemporal_ball_query(label, pts, lengths, finite, backend):
    q = cloud(M, seed=1)
    n = pts.shape[1] if isinstance(pts, torch.Tensor) and pts.dim() == 3 else N
    b = pts.shape[0] if isinstance(pts, torch.Tensor) and pts.dim() == 3 else B
    pt = torch.arange(n).remainder(2).expand(b, n)
    qt = torch.zeros(b, M, dtype=torch.long)
    for radius in ([0.5, 0.7], [0.5], [0.7, 0.5], [0.0, 0.5], 0.5):
        _check(lambda: ops.spatiotemporal_ball_query(q[:b], pts, radius, 4, query_time=qt, point_time=pt,
                                                     point_lengths=lengths, backend=backend),
               ("query", "points", "radius", "nsample", "time", "lengths"), finite)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("label,pts,lengths,finite", BAD, ids=[b[0] for b in BAD])
def test_knn_and_idw(label, pts, lengths, finite, backend):
    q = cloud(M, seed=1)
    vals = torch.rand(B, N, 2)
    for k in (1, 3, N + 1, 0):
        _check(lambda: ops.knn(q, pts, k, point_lengths=lengths, backend=backend),
               ("query", "points", "k", "lengths"), finite)
        _check(lambda: ops.knn(pts, q, min(k, M), query_lengths=lengths, backend=backend),
               ("query", "points", "k", "lengths"), finite)
        v = vals if not isinstance(pts, torch.Tensor) or pts.shape[:2] == (B, N) else torch.rand(*pts.shape[:2], 2) \
            if pts.dim() == 3 else vals
        _check(lambda: ops.idw_interpolate(q, pts, v, k, point_lengths=lengths, backend=backend),
               ("query", "points", "values", "k", "lengths"), finite)


@pytest.mark.parametrize("label,pts,lengths,finite", BAD, ids=[b[0] for b in BAD])
def test_gather(label, pts, lengths, finite):
    for idx in (torch.zeros(B, 3, dtype=torch.long), torch.full((B, 3), N), torch.full((B, 3), -1),
                torch.zeros(B, 3), torch.zeros(B + 1, 3, dtype=torch.long)):
        _check(lambda: ops.gather(pts, idx, lengths=lengths), ("values", "idx", "lengths"), finite)


@pytest.mark.parametrize("label,pts,lengths,finite", BAD, ids=[b[0] for b in BAD])
def test_chain_flow(label, pts, lengths, finite):
    if isinstance(pts, torch.Tensor) and pts.dim() == 3:
        seq = torch.stack([pts, pts], 1)  # (B, 2, N, 3)
    else:
        seq = pts
    flow = torch.zeros_like(seq) if isinstance(seq, torch.Tensor) else seq
    lens = None if lengths is None else torch.stack([lengths, lengths], 1)
    _check(lambda: ops.chain_flow(seq, flow, lengths=lens), ("points", "backward_flow", "lengths", "k", "p"), finite)
    _check(lambda: ops.chain_flow(seq, flow, k=0), ("points", "backward_flow", "k"), finite)


NETWORKS = {
    "meteornet_cls": dict(npoints=(16, 8, 4), num_frames=2),
    "pointnet2_cls": dict(npoints=(16, 8, 4)),
    "meteornet_seg_s": dict(npoints=(16, 8, 4, 2), num_frames=2),
    "pointnet2_seg": dict(npoints=(16, 8, 4, 2)),
    "meteornet_flow": dict(npoints=(16, 8, 4, 2), num_frames=3),
    "flownet3d": dict(npoints=(16, 8, 4, 2)),
}


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_networks(name):
    torch.manual_seed(0)
    model = create_model(name, **NETWORKS[name]).eval()
    T = model.config.get("num_frames", 1 if "pointnet2" in name else 2)
    C = model.config["in_channels"]
    good = torch.rand(B, T, 40, 3)
    feats = torch.rand(B, T, 40, C) if C else None
    nan = good.clone()
    nan[1, 0, 3, 1] = math.nan
    cases = [
        ("good", good, feats, True), ("nan", nan, feats, False), ("batch 0", good[:0], None if C == 0 else feats[:0], True),
        ("no points", good[:, :, :0], None if C == 0 else feats[:, :, :0], True),
        ("too few points", good[:, :, :3], None if C == 0 else feats[:, :, :3], True),
        ("float64", good.double(), None if C == 0 else feats.double(), True),
        ("wrong frames", torch.rand(B, T + 1, 40, 3), None if C == 0 else torch.rand(B, T + 1, 40, C), True),
        ("3-D points", good[:, 0], None if C == 0 else feats[:, 0], True),
        ("features missing", good, None, True), ("features of another size", good, torch.rand(B, T, 40, C + 2), True),
        ("duplicates", good[:, :, :1].expand(B, T, 40, 3).contiguous(), feats, True),
    ]
    with torch.no_grad():
        for label, p, f, finite in cases:
            _check(lambda: model(p, f), ("points", "features", "frame", "channels", "npoint", "float", "dtype"), finite)


def test_mixed_devices_are_refused_by_name():
    """A meta-device tensor stands for another device than the CPU's (this machine has one)."""
    q, p = cloud(M), cloud()
    meta = p.to("meta")
    names = ("query", "points", "device", "values")
    _check(lambda: ops.ball_query(q, meta, 0.5, 4), names, True)
    _check(lambda: ops.knn(q, meta, 2), names, True)
    _check(lambda: ops.idw_interpolate(q, p, torch.rand(B, N, 2).to("meta"), 2), names, True)
    _check(lambda: ops.gather(meta, torch.zeros(B, 2, dtype=torch.long)), ("values", "idx", "device"), True)


def test_outcome_counts_of_the_matrix(capsys):
    """Runs last in this module: every case of the matrix above ended in a result or a named
    error (a failure of either kind fails its own test)."""
    total = sum(OUTCOMES.values())
    with capsys.disabled():
        print(f"\nfuzz matrix: {total} calls, {OUTCOMES['result']} results, {OUTCOMES['named error']} named errors")
    assert total > 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(0, 30), m=st.integers(0, 10), b=st.integers(0, 3), k=st.integers(-1, 12),
       radius=st.floats(-1.0, 2.0, allow_nan=False), lens=st.lists(st.integers(-2, 35), min_size=0, max_size=3),
       backend=st.sampled_from(BACKENDS))
def test_random_shapes_and_lengths(n, m, b, k, radius, lens, backend):
    pts, q = cloud(n, b=b), cloud(m, b=b, seed=1)
    lengths = torch.tensor(lens) if lens else None
    names = ("query", "points", "radius", "nsample", "k", "lengths", "npoint", "xyz")
    _check(lambda: ops.ball_query(q, pts, radius, k, point_lengths=lengths, backend=backend), names, True)
    _check(lambda: ops.knn(q, pts, k, point_lengths=lengths, backend=backend), names, True)
    _check(lambda: ops.farthest_point_sample(pts, k, lengths=lengths, backend=backend), names, True)
    _check(lambda: ops.idw_interpolate(q, pts, torch.rand(b, n, 2), max(k, 1), point_lengths=lengths,
                                       backend=backend), (*names, "values"), True)
