"""The ops as registered PyTorch ops (``torch.ops.meteornet.*``): schemas, fake (meta)
implementations, traced graphs that keep the value checks."""

import pytest
import torch

from meteornet import ops

OPS = ("farthest_point_sample", "ball_query", "knn")


def _clouds(B=2, N=64, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, 3, generator=g, dtype=dtype)


def _cases():
    x = _clouds()
    x64 = _clouds(dtype=torch.float64)
    lens = torch.tensor([64, 40])
    q = x[:, :16].contiguous()
    T = 3
    pts = _clouds(1, 90, seed=1)
    ptime = torch.arange(T).repeat_interleave(30).unsqueeze(0)
    qtime = ptime[:, ::6].contiguous()
    chained = torch.rand(1, 15, T, 3, generator=torch.Generator().manual_seed(2))
    fps = torch.ops.meteornet.farthest_point_sample
    ball = torch.ops.meteornet.ball_query
    knn = torch.ops.meteornet.knn
    return [
        (fps, (x, 8, None, -1, None, False, "auto")),
        (fps, (x64, 8, lens, 0, None, False, "auto")),
        (fps, (x, 8, lens, -2, torch.tensor([0.3, 0.9], dtype=torch.float64), False, "torch")),
        (fps, (x[:, :6], 8, None, 2, None, True, "auto")),
        (ball, (q.unsqueeze(2), x, None, None, None, None, [0.3], False, 8, True, 0, "auto")),
        (ball, (q.unsqueeze(2), x, None, None, torch.tensor([16, 5]), lens, [0.3], False, 8, False, 0, "torch")),
        (ball, (pts[:, ::6].unsqueeze(2).contiguous(), pts, qtime, ptime, None, None, [0.2, 0.3, 0.4], False, 12, True,
                65535, "auto")),
        (ball, (chained, pts, qtime, ptime, None, None, [0.3], True, 12, True, T - 1, "auto")),
        (knn, (q, x, None, None, 3, "auto")),
        (knn, (q.double(), x64, torch.tensor([16, 3]), lens, 5, "torch")),
    ]


def test_the_ops_are_registered_in_the_meteornet_namespace():
    for name in OPS:
        op = getattr(torch.ops.meteornet, name)
        assert op.default._schema.name == f"meteornet::{name}"


@pytest.mark.parametrize("case", range(len(_cases())))
def test_opcheck(case):
    op, args = _cases()[case]
    torch.library.opcheck(op, args)


def test_the_fake_implementations_give_the_real_shapes_and_dtypes():
    from torch._subclasses.fake_tensor import FakeTensorMode

    for op, args in _cases():
        real = op(*args)
        with FakeTensorMode() as mode:
            fake_args = [mode.from_tensor(a) if isinstance(a, torch.Tensor) else a for a in args]
            fake = op(*fake_args)
        real = real if isinstance(real, tuple) else (real,)
        fake = fake if isinstance(fake, tuple) else (fake,)
        assert [(r.shape, r.dtype) for r in real] == [(f.shape, f.dtype) for f in fake]


def _compiled(fn):
    torch._dynamo.reset()
    return torch.compile(fn, fullgraph=True, backend="eager")


def test_each_public_op_traces_whole_and_equals_eager():
    x = _clouds(2, 200)
    q = x[:, :20].contiguous()
    lens = torch.tensor([200, 120])
    ptime = torch.arange(2).repeat_interleave(100).expand(2, 200).contiguous()
    qtime = ptime[:, :20].contiguous()
    vals = torch.randn(2, 200, 5)

    def f(x, q, lens, ptime, qtime, vals):
        s = ops.farthest_point_sample(x, 16, lengths=lens)
        b = ops.ball_query(q, x, 0.25, 8, point_lengths=lens)
        st = ops.spatiotemporal_ball_query(q, x, [0.2, 0.3], 8, query_time=qtime, point_time=ptime)
        k = ops.knn(q, x, 3, point_lengths=lens)
        i = ops.idw_interpolate(q, x, vals, k=3, point_lengths=lens)
        g = ops.gather(vals, k.idx)
        return s, b.idx, b.count, b.dists2, st.idx, st.count, k.idx, k.dists2, i, g

    want = f(x, q, lens, ptime, qtime, vals)
    got = _compiled(f)(x, q, lens, ptime, qtime, vals)
    for w, g in zip(want, got):
        assert torch.equal(w, g)


def test_a_traced_graph_still_refuses_bad_values():
    """The Python wrappers skip value scans while tracing; the registered ops run them."""
    x = _clouds(1, 50)
    f = _compiled(lambda x, lens: ops.farthest_point_sample(x, 8, lengths=lens))
    assert f(x, torch.tensor([50])).shape == (1, 8)
    with pytest.raises(ValueError, match="npoint=8 exceeds the 5 points of cloud 0"):
        f(x, torch.tensor([5]))
    with pytest.raises(ValueError, match="lengths must be <= 50, got a value of 51"):
        f(x, torch.tensor([51]))
    bad = x.clone()
    bad[0, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="xyz contains NaN or inf"):
        f(bad, torch.tensor([50]))
    k = _compiled(lambda q, x: ops.knn(q, x, 3))
    with pytest.raises(ValueError, match="query contains NaN or inf"):
        k(bad[:, :4], x)


def test_gradients_flow_through_the_distances_of_traced_ops():
    x = _clouds(1, 80).requires_grad_()
    q = _clouds(1, 10, seed=3).requires_grad_()

    def f(q, x):
        return ops.ball_query(q, x, 0.4, 6).dists2.sum() + ops.knn(q, x, 2).dists2.sum()

    f(q, x).backward()
    gq, gx = q.grad.clone(), x.grad.clone()
    q.grad = x.grad = None
    _compiled(f)(q, x).backward()
    torch.testing.assert_close(q.grad, gq)
    torch.testing.assert_close(x.grad, gx)
