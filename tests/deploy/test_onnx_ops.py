"""The ONNX translations of the registered ops against the ops themselves, in stock ONNX
Runtime: sampled and grouped indices exactly, distances bit for bit, on random clouds of
sizes the graph was not exported with."""

import numpy as np
import pytest
import torch

from meteornet import ops

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")


def _session(module, args, names, tmp_path, search="blocks"):
    from meteornet.deploy.onnx_ops import translations

    d = torch.export.Dim.AUTO
    prog = torch.onnx.export(module.eval(), args, dynamo=True, custom_translation_table=translations(search),
                             opset_version=18,
                             input_names=names, dynamic_shapes=tuple({0: d, 1: d} for _ in args), verbose=False)
    path = tmp_path / "op.onnx"
    prog.save(str(path))
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _same(got, want):
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w.numpy())


class FPS(torch.nn.Module):
    def __init__(self, **kw):
        super().__init__()
        self.kw = kw

    def forward(self, x):
        return ops.farthest_point_sample(x, 24, **self.kw)


class FPSLengths(torch.nn.Module):
    def forward(self, x, lens):
        return ops.farthest_point_sample(x, 24, lengths=lens, allow_repeat=True)


@pytest.mark.slow
@pytest.mark.parametrize("kw", [{}, {"start": "first"}, {"start": 3}], ids=["lexmin", "first", "index"])
def test_farthest_point_sample(kw, tmp_path):
    s = _session(FPS(**kw), (torch.rand(2, 200, 3),), ["x"], tmp_path)
    for B, N, seed in ((2, 200, 1), (3, 517, 2)):
        x = torch.rand(B, N, 3, generator=torch.Generator().manual_seed(seed))
        x[:, 5] = x[:, 9]  # duplicate points: ties
        _same(s.run(None, {"x": x.numpy()}), [ops.farthest_point_sample(x, 24, **kw)])


@pytest.mark.slow
def test_farthest_point_sample_with_lengths_and_repeats(tmp_path):
    s = _session(FPSLengths(), (torch.rand(2, 100, 3), torch.tensor([100, 60])), ["x", "lens"], tmp_path)
    x = torch.rand(2, 300, 3)
    for lens in ([300, 17], [40, 250]):
        lens = torch.tensor(lens)
        _same(s.run(None, {"x": x.numpy(), "lens": lens.numpy()}),
              [ops.farthest_point_sample(x, 24, lengths=lens, allow_repeat=True)])


class FPSMany(torch.nn.Module):
    def __init__(self, **kw):
        super().__init__()
        self.kw = kw

    def forward(self, x, lens):
        return ops.farthest_point_sample(x, 300, lengths=lens, **self.kw)


@pytest.mark.slow
@pytest.mark.parametrize("kw", [{}, {"start": "first"}], ids=["lexmin", "first"])
def test_farthest_point_sample_on_large_clouds_takes_the_block_loop_and_gives_the_same_picks(kw, tmp_path):
    """Clouds of FPS_BLOCKS_FROM points or more run the block loop (the ``If`` on N), which must
    pick what the kernels pick: random clouds, clouds on an integer grid (distances tie
    everywhere), duplicated points, a cloud shorter than the tensor; two clouds at once."""
    from meteornet.deploy.onnx_fps import FPS_BLOCKS_FROM

    s = _session(FPSMany(**kw), (torch.rand(2, 400, 3), torch.tensor([400, 300])), ["x", "lens"], tmp_path)
    g = torch.Generator().manual_seed(0)
    N = FPS_BLOCKS_FROM + 37
    grid = torch.randint(0, 40, (2, N, 3), generator=g).float() * 0.5
    scan = torch.rand(2, N, 3, generator=g) * torch.tensor([60.0, 60.0, 3.0])
    scan[:, 100:200] = scan[:, 300:400]
    for x, lens in ((scan, [N, N - 5000]), (grid, [N, N])):
        lens = torch.tensor(lens)
        _same(s.run(None, {"x": x.numpy(), "lens": lens.numpy()}),
              [ops.farthest_point_sample(x, 300, lengths=lens, **kw)])


@pytest.mark.slow
def test_the_fps_loops_keep_their_carried_values_in_order_whatever_the_hash_seed():
    """onnxscript 0.7 names a ``Loop``'s outputs in a set's order, which for five or more carried
    values can differ from the body's (by the hash seed): every loop of the FPS graph must list
    its outputs in its body's order, checked in processes with three hash seeds."""
    import os
    import subprocess
    import sys

    code = (
        "from meteornet.deploy.onnx_fps import _fps_loops\n"
        "def loops(g):\n"
        "    for n in g.node:\n"
        "        for a in n.attribute:\n"
        "            if a.g.node:\n"
        "                if n.op_type == 'Loop':\n"
        "                    yield n, a.g\n"
        "                yield from loops(a.g)\n"
        "stem = lambda name: name.rsplit('_', 1)[0] if name.rsplit('_', 1)[-1].isdigit() else name\n"
        "found = 0\n"
        "for n, body in loops(_fps_loops.to_model_proto().graph):\n"
        "    found += 1\n"
        "    outs = [stem(o) for o in n.output]\n"
        "    body_outs = [stem(o.name) for o in body.output][1:]\n"
        "    assert outs == body_outs, (outs, body_outs)\n"
        "assert found == 2, found\n"
    )
    for seed in (0, 1, 4):  # with five carried values, seeds 1 and 4 broke the order
        env = {**os.environ, "PYTHONHASHSEED": str(seed)}
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (seed, r.stderr[-2000:])


class Ball(torch.nn.Module):
    def __init__(self, mode, nsample=12, radius=0.25):
        super().__init__()
        self.mode, self.nsample, self.radius = mode, nsample, radius

    def forward(self, q, x):
        r = ops.ball_query(q, x, self.radius, self.nsample, mode=self.mode)
        return r.idx, r.dists2, r.count


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["nearest", "first"])
def test_ball_query(mode, tmp_path):
    s = _session(Ball(mode), (torch.rand(2, 30, 3), torch.rand(2, 200, 3)), ["q", "x"], tmp_path)
    for B, M, N in ((2, 30, 200), (1, 77, 999), (2, 5, 8)):  # N = 8 < nsample: the slots past N repeat
        x = torch.rand(B, N, 3)
        q = torch.cat([x[:, : M // 2], torch.rand(B, M - M // 2, 3) * 1.5], dim=1)  # some queries far from all
        r = ops.ball_query(q, x, 0.25, 12, mode=mode)
        _same(s.run(None, {"q": q.numpy(), "x": x.numpy()}), [r.idx, r.dists2, r.count])


class SpaceTime(torch.nn.Module):
    def __init__(self, radius, mode="nearest"):
        super().__init__()
        self.radius, self.mode = radius, mode

    def forward(self, q, x, qt, pt):
        r = ops.spatiotemporal_ball_query(q, x, self.radius, 16, query_time=qt, point_time=pt, mode=self.mode)
        return r.idx, r.dists2, r.count


def _frames(B, T, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(B, T * n, 3, generator=g)
    t = torch.arange(T).view(T, 1).expand(T, n).reshape(1, -1).expand(B, -1).contiguous()
    return x, t


@pytest.mark.slow
@pytest.mark.parametrize("radius", [[0.2, 0.3], 0.25, [0.2, 0.25, 0.3, 0.35]], ids=["list", "scalar", "long-list"])
def test_spatiotemporal_ball_query_direct(radius, tmp_path):
    x, t = _frames(2, 3, 50)
    s = _session(SpaceTime(radius), (x[:, ::5].contiguous(), x, t[:, ::5].contiguous(), t), ["q", "x", "qt", "pt"], tmp_path)
    for B, T, n in ((2, 3, 50), (1, 3, 333)):
        x, t = _frames(B, T, n, seed=n)
        q, qt = x[:, ::7].contiguous(), t[:, ::7].contiguous()
        r = ops.spatiotemporal_ball_query(q, x, radius, 16, query_time=qt, point_time=t)
        _same(s.run(None, {"q": q.numpy(), "x": x.numpy(), "qt": qt.numpy(), "pt": t.numpy()}), [r.idx, r.dists2, r.count])


@pytest.mark.slow
def test_spatiotemporal_ball_query_frame_offsets_up_to_the_table_and_past_it(tmp_path):
    """Frame numbers far apart (an offset of 1,023 both ways: no neighbour, as the op) give the op's
    results; times further apart than the graph's radius table reaches are refused by ONNX Runtime,
    not answered (there the table would wrap), at every offset past it."""
    from meteornet.deploy.onnx_search import MAX_OFFSET

    x, t = _frames(1, 3, 60)
    s = _session(SpaceTime([0.2, 0.3]), (x[:, ::5].contiguous(), x, t[:, ::5].contiguous(), t), ["q", "x", "qt", "pt"],
                 tmp_path)
    t = torch.where(t == 2, torch.full_like(t, MAX_OFFSET), t)  # frames 0, 1 and 1023
    q, qt = x[:, ::3].contiguous(), t[:, ::3].contiguous()
    r = ops.spatiotemporal_ball_query(q, x, [0.2, 0.3], 16, query_time=qt, point_time=t)
    assert (r.count > 0).all()
    _same(s.run(None, {"q": q.numpy(), "x": x.numpy(), "qt": qt.numpy(), "pt": t.numpy()}), [r.idx, r.dists2, r.count])
    for far in (MAX_OFFSET + 1, 2 * MAX_OFFSET, 2 * MAX_OFFSET + 1, 10**6):
        with pytest.raises(Exception, match="(?i)out of bounds|indices"):
            s.run(None, {"q": q.numpy(), "x": x.numpy(), "qt": torch.where(qt == MAX_OFFSET, far, qt).numpy(),
                         "pt": torch.where(t == MAX_OFFSET, far, t).numpy()})


@pytest.mark.slow
def test_spatiotemporal_ball_query_chained(tmp_path):
    T = 3
    x, t = _frames(2, T, 40)
    qpos = x[:, ::4].unsqueeze(2).expand(-1, -1, T, -1) + 0.05 * torch.randn(2, 30, T, 3)
    s = _session(SpaceTime([0.3]), (qpos.contiguous(), x, t[:, ::4].contiguous(), t), ["q", "x", "qt", "pt"], tmp_path)
    for n in (40, 211):
        x, t = _frames(2, T, n, seed=n)
        M = x[:, ::4].shape[1]
        qpos = (x[:, ::4].unsqueeze(2).expand(-1, -1, T, -1) + 0.05 * torch.randn(2, M, T, 3)).contiguous()
        qt = t[:, ::4].contiguous()
        r = ops.spatiotemporal_ball_query(qpos, x, [0.3], 16, query_time=qt, point_time=t)
        _same(s.run(None, {"q": qpos.numpy(), "x": x.numpy(), "qt": qt.numpy(), "pt": t.numpy()}),
              [r.idx, r.dists2, r.count])


class KNN(torch.nn.Module):
    def forward(self, q, x):
        r = ops.knn(q, x, 5)
        return r.idx, r.dists2


@pytest.mark.slow
def test_knn(tmp_path):
    s = _session(KNN(), (torch.rand(2, 30, 3), torch.rand(2, 200, 3)), ["q", "x"], tmp_path)
    for B, M, N in ((2, 30, 200), (3, 101, 1234)):
        x = torch.rand(B, N, 3)
        x[:, 7] = x[:, 3]  # equal distances: ties by lower index
        q = torch.rand(B, M, 3)
        r = ops.knn(q, x, 5)
        _same(s.run(None, {"q": q.numpy(), "x": x.numpy()}), [r.idx, r.dists2])
    # the graph searches each block of queries among the points of its box and the queries whose 5th
    # neighbour may lie outside it densely: queries far from every point (all dense), two far clusters
    # with queries between them (both kinds), and a dense cloud of many queries (the boxes alone)
    g = torch.Generator().manual_seed(3)
    x = torch.rand(2, 3000, 3, generator=g)
    x[:, 1500:] += torch.tensor([20.0, 0.0, 0.0])
    for q in (torch.rand(2, 40, 3, generator=g) + 50.0, torch.rand(2, 300, 3, generator=g) * torch.tensor([21.0, 1.0, 1.0]),
              x[:, ::4] + 0.01 * torch.randn(2, 750, 3, generator=g)):
        r = ops.knn(q, x, 5)
        _same(s.run(None, {"q": q.numpy(), "x": x.numpy()}), [r.idx, r.dists2])


class WithLengths(torch.nn.Module):
    def forward(self, q, x, ql, pl):
        b = ops.ball_query(q, x, 0.3, 8, query_lengths=ql, point_lengths=pl)
        k = ops.knn(q, x, 4, query_lengths=ql, point_lengths=pl)
        return b.idx, b.dists2, b.count, k.idx, k.dists2


@pytest.mark.slow
def test_ball_query_and_knn_with_lengths(tmp_path):
    s = _session(WithLengths(), (torch.rand(2, 20, 3), torch.rand(2, 100, 3), torch.tensor([20, 7]), torch.tensor([100, 40])),
                 ["q", "x", "ql", "pl"], tmp_path)
    for M, N, ql, pl in ((20, 100, [20, 7], [100, 40]), (33, 250, [5, 33], [12, 250])):
        q, x = torch.rand(2, M, 3), torch.rand(2, N, 3)
        ql, pl = torch.tensor(ql), torch.tensor(pl)
        b = ops.ball_query(q, x, 0.3, 8, query_lengths=ql, point_lengths=pl)
        k = ops.knn(q, x, 4, query_lengths=ql, point_lengths=pl)
        got = s.run(None, {"q": q.numpy(), "x": x.numpy(), "ql": ql.numpy(), "pl": pl.numpy()})
        _same(got, [b.idx, b.dists2, b.count, k.idx, k.dists2])


class Bags(torch.nn.Module):
    def __init__(self, include_last_offset=False):
        super().__init__()
        self.last = include_last_offset

    def forward(self, weight, idx, offsets, w):
        return torch.nn.functional.embedding_bag(idx, weight, offsets, mode="sum", per_sample_weights=w,
                                                 include_last_offset=self.last)


@pytest.mark.slow
@pytest.mark.parametrize("last", [False, True], ids=["offsets", "include_last_offset"])
def test_weighted_embedding_bag_sum_is_one_scatter_not_a_loop(last, tmp_path):
    import onnx

    g = torch.Generator().manual_seed(0)
    args = (torch.randn(40, 8), torch.randint(0, 40, (30,)), torch.tensor([0, 4, 4, 11, 29] + ([30] if last else [])),
            torch.rand(30))
    s = _session(Bags(last), args, ["weight", "idx", "offsets", "w"], tmp_path)
    kinds = {n.op_type for n in onnx.load(str(tmp_path / "op.onnx")).graph.node}
    assert "Loop" not in kinds and "SequenceInsert" not in kinds and "ScatterND" in kinds
    for L, rows, starts in ((30, 40, [0, 4, 4, 11, 29]), (200, 7, [0, 0, 50, 51, 51, 199, 200]), (1, 3, [0])):
        weight, idx, w = torch.randn(rows, 5, generator=g), torch.randint(0, rows, (L,), generator=g), torch.rand(L, generator=g)
        offsets = torch.tensor(starts + ([L] if last and starts[-1] != L else []))  # empty bags, an empty last bag
        want = torch.nn.functional.embedding_bag(idx, weight, offsets, mode="sum", per_sample_weights=w,
                                                 include_last_offset=last)
        got = s.run(None, {"weight": weight.numpy(), "idx": idx.numpy(), "offsets": offsets.numpy(), "w": w.numpy()})[0]
        assert got.shape == tuple(want.shape)
        np.testing.assert_allclose(got, want.numpy(), rtol=1e-6, atol=1e-6)


@pytest.mark.slow
def test_the_dense_searches_give_the_block_searches_results(tmp_path):
    """``translations(search="dense")``, the reference the block search is timed against."""
    s = _session(WithLengths(), (torch.rand(2, 20, 3), torch.rand(2, 100, 3), torch.tensor([20, 7]), torch.tensor([100, 40])),
                 ["q", "x", "ql", "pl"], tmp_path, search="dense")
    q, x = torch.rand(2, 33, 3), torch.rand(2, 250, 3)
    ql, pl = torch.tensor([5, 33]), torch.tensor([12, 250])
    b = ops.ball_query(q, x, 0.3, 8, query_lengths=ql, point_lengths=pl)
    k = ops.knn(q, x, 4, query_lengths=ql, point_lengths=pl)
    _same(s.run(None, {"q": q.numpy(), "x": x.numpy(), "ql": ql.numpy(), "pl": pl.numpy()}),
          [b.idx, b.dists2, b.count, k.idx, k.dists2])


def test_an_unknown_search_is_refused():
    from meteornet.deploy.onnx_ops import translations

    with pytest.raises(ValueError, match="search must be 'blocks' or 'dense', got 'grid'"):
        translations("grid")
