"""Side-by-side timing of the ops against peer libraries (``meteornet bench ops``).

All implementations of one op run in the same process, round-robin (one call of each
in turn, repeated), so that machine noise hits them alike; the table quotes medians
and the ratio of each time to the fastest *peer library* of that row group (below 1:
we are faster). Sizes are those MeteorNet-seg meets: 16384 points (2 frames of 8192,
or 3 of ~5461), 2048 FPS centres, nsample 32, kNN k=3 from 16384 queries to 2048
points. Peers are used where they are installed (``pip install meteornet[bench]``):
pykdtree, SciPy, fpsample, and open3d / torch-cluster / PyTorch3D if present.
"""

from __future__ import annotations

import numpy as np
import torch

from .. import ops
from .common import R, Row, _optional, _slab

def _same_sets(ref_idx: torch.Tensor, ref_cnt: torch.Tensor):
    """Checker: fraction of rows whose neighbour set equals ours."""

    def check(res) -> str:
        idx, cnt = res
        same = 0
        for i in range(ref_idx.shape[0]):
            a = set(ref_idx[i, : int(ref_cnt[i])].tolist())
            b = set(idx[i, : int(cnt[i])].tolist())
            same += a == b
        return f"{100.0 * same / ref_idx.shape[0]:.2f}% rows equal"

    return check


def _kd_ball(tree_cls, pts: np.ndarray, centres: np.ndarray, r: float, k: int, n: int, **kw):
    d, i = tree_cls(pts).query(centres, k=k, distance_upper_bound=r, **kw)
    i = np.asarray(i, dtype=np.int64)
    cnt = (i < n).sum(1)
    return torch.from_numpy(i), torch.from_numpy(cnt)


def _kd_spatiotemporal(pts, ptime, centres, ctime, radii, k):
    """Exact Meteor neighbourhood by kd-trees: one pykdtree per frame, each centre group
    queried with its own radius r(|dt|), then the per-frame candidates merged to the
    k nearest. ``centres`` (M, 3) or (M, T, 3)."""
    from pykdtree.kdtree import KDTree

    T = int(ptime.max()) + 1
    M = centres.shape[0]
    d_all = np.full((M, T * k), np.inf, dtype=np.float32)
    i_all = np.zeros((M, T * k), dtype=np.int64)
    for f in range(T):
        ids = np.flatnonzero(ptime == f)
        tree = KDTree(pts[ids])
        for t in range(T):
            dt = abs(f - t)
            rows = np.flatnonzero(ctime == t)
            if dt >= len(radii) or not len(rows):
                continue
            q = centres[rows] if centres.ndim == 2 else centres[rows, f]
            d, i = tree.query(np.ascontiguousarray(q), k=k, distance_upper_bound=radii[dt])
            ok = np.isfinite(d)
            d_all[rows, f * k : (f + 1) * k] = np.where(ok, d, np.inf)
            i_all[rows, f * k : (f + 1) * k] = np.where(ok, ids[np.minimum(i, len(ids) - 1)], 0)
    order = np.argsort(d_all, axis=1, kind="stable")[:, :k]
    idx = np.take_along_axis(i_all, order, 1)
    cnt = np.isfinite(np.take_along_axis(d_all, order, 1)).sum(1)
    return torch.from_numpy(idx), torch.from_numpy(cnt)


N, S, K = 16384, 2048, 32
class _Peers:
    def __init__(self) -> None:
        self.pykdtree = _optional("pykdtree.kdtree")
        self.scipy_spatial = _optional("scipy.spatial")
        self.fpsample = _optional("fpsample")
        self.torch_cluster = _optional("torch_cluster")
        self.o3d_ml = _optional("open3d.ml.torch")
        self.o3d_core = _optional("open3d.core") if self.o3d_ml is not None else None
        self.p3d = _optional("pytorch3d.ops")


def _fps_group(gen, peers: _Peers, B: int, quick: bool) -> tuple[str, list[Row]]:
    xyz = torch.cat([_slab(gen, N) for _ in range(B)])
    ref = ops.farthest_point_sample(xyz, S, start="first", backend="numba")
    rows = [
        Row("meteornet numba (lexmin start)", "exact, order-independent", lambda: ops.farthest_point_sample(xyz, S)),
        Row("meteornet numba (start 0)", "exact, start 0", lambda: ops.farthest_point_sample(xyz, S, start="first")),
    ]
    if not quick:
        rows.append(Row("meteornet torch (CUDA path, on CPU)", "exact, start 0",
                        lambda: ops.farthest_point_sample(xyz, S, start="first", backend="torch"), check=_exact_idx(ref), slow=True))
    if peers.fpsample is not None:
        arrs = [xyz[b].numpy() for b in range(B)]
        fps = peers.fpsample
        rows.append(Row("fpsample bucket_fps_kdline h=5", "exact FPS, start not honoured",
                        lambda: [fps.bucket_fps_kdline_sampling(a, S, h=5) for a in arrs], peer=True))
        rows.append(Row("fpsample fps_sampling", "exact, start 0",
                        lambda: [fps.fps_sampling(a, S, start_idx=0) for a in arrs], peer=True,
                        check=lambda out: "identical" if all(np.array_equal(o, ref[b].numpy()) for b, o in enumerate(out)) else "DIFFERS"))
    if peers.torch_cluster is not None:
        flat, batch = xyz.reshape(-1, 3), torch.arange(B).repeat_interleave(N)
        rows.append(Row("torch-cluster fps", "exact, start 0",
                        lambda: peers.torch_cluster.fps(flat, batch, ratio=S / N, random_start=False), peer=True))
    if peers.o3d_ml is not None:
        rows.append(Row("open3d.ml furthest_point_sampling", "exact, start 0",
                        lambda: peers.o3d_ml.ops.furthest_point_sampling(xyz, S), peer=True))
    if peers.p3d is not None:
        rows.append(Row("pytorch3d sample_farthest_points", "exact, start 0",
                        lambda: peers.p3d.sample_farthest_points(xyz, K=S, random_start_point=False), peer=True))
    return f"FPS {N} -> {S}, B={B}", rows


def _exact_idx(ref: torch.Tensor):
    return lambda out: "identical" if torch.equal(getattr(out, "idx", out), ref) else "DIFFERS"


def _ball_group(gen, peers: _Peers, quick: bool) -> tuple[str, list[Row]]:
    pts = _slab(gen, N)
    centres = ops.gather(pts, ops.farthest_point_sample(pts, S))
    ref = ops.ball_query(centres, pts, R, K)
    same = _same_sets(ref.idx[0], ref.count[0])
    pn, cn = pts[0].numpy(), centres[0].numpy()
    rows = [
        Row("meteornet numba", "32 nearest in r", lambda: ops.ball_query(centres, pts, R, K)),
        Row("meteornet numba, mode=first", "32 first in r (PointNet++)", lambda: ops.ball_query(centres, pts, R, K, mode="first")),
    ]
    if not quick:
        rows.append(Row("meteornet torch (CUDA path, on CPU)", "32 nearest in r",
                        lambda: ops.ball_query(centres, pts, R, K, backend="torch"), check=_exact_idx(ref.idx), slow=True))
    if peers.pykdtree is not None:
        rows.append(Row("pykdtree query(k=32, upper bound r)", "32 nearest in r",
                        lambda: _kd_ball(peers.pykdtree.KDTree, pn, cn, R, K, N), peer=True, check=same))
    if peers.scipy_spatial is not None:
        rows.append(Row("scipy cKDTree query(k=32, upper bound r, workers=-1)", "32 nearest in r",
                        lambda: _kd_ball(peers.scipy_spatial.cKDTree, pn, cn, R, K, N, workers=-1), peer=True, check=same))
    if peers.o3d_ml is not None:
        rows.append(Row("open3d.ml ball_query", "32 first in r", lambda: peers.o3d_ml.ops.ball_query(pts, centres, R, K), peer=True))
    if peers.o3d_core is not None:
        o3c = peers.o3d_core

        def o3d_hybrid():
            nns = o3c.nns.NearestNeighborSearch(o3c.Tensor.from_numpy(pn))
            nns.hybrid_index(R)
            idx, _, cnt = nns.hybrid_search(o3c.Tensor.from_numpy(cn), R, K)
            return torch.from_numpy(idx.numpy().astype(np.int64)), torch.from_numpy(cnt.numpy().astype(np.int64))

        rows.append(Row("open3d core.nns hybrid_index + hybrid_search", "32 nearest in r", o3d_hybrid, peer=True, check=same))
    if peers.torch_cluster is not None:
        rows.append(Row("torch-cluster radius", "any 32 in r",
                        lambda: peers.torch_cluster.radius(pts[0], centres[0], R, max_num_neighbors=K), peer=True))
    return f"Ball query: {S} centres, {N} points, r={R}, nsample={K}", rows


def _st_group(gen, peers: _Peers, T: int, radii: list[float], quick: bool) -> tuple[str, list[Row]]:
    n = N // T
    pts = torch.cat([_slab(gen, n) + torch.tensor([0.005 * t, 0.0, 0.0]) for t in range(T)], 1)
    ptime = torch.arange(T).repeat_interleave(n).unsqueeze(0)
    cidx = ops.farthest_point_sample(pts, S)
    centres, ctime = ops.gather(pts, cidx), ops.gather(ptime, cidx)
    # chained: each centre's position in every frame (a known motion of 0.005 per frame)
    shift = (torch.arange(T).view(1, 1, T, 1) - ctime.view(1, S, 1, 1)) * torch.tensor([0.005, 0.0, 0.0])
    chained = centres.unsqueeze(2) + shift
    kw = dict(query_time=ctime, point_time=ptime)
    ref_d = ops.spatiotemporal_ball_query(centres, pts, radii, K, **kw)
    ref_c = ops.spatiotemporal_ball_query(chained, pts, radii, K, **kw)
    pn, tn, cn, ctn, chn = pts[0].numpy(), ptime[0].numpy(), centres[0].numpy(), ctime[0].numpy(), chained[0].numpy()
    rows = [
        Row("meteornet numba, direct", "32 nearest, r(|dt|)", lambda: ops.spatiotemporal_ball_query(centres, pts, radii, K, **kw)),
        Row("meteornet numba, chained (B,M,T,3)", "32 nearest, r(|dt|)", lambda: ops.spatiotemporal_ball_query(chained, pts, radii, K, **kw)),
    ]
    if not quick:
        rows.append(Row("meteornet torch (CUDA path, on CPU), direct", "32 nearest, r(|dt|)",
                        lambda: ops.spatiotemporal_ball_query(centres, pts, radii, K, backend="torch", **kw), check=_exact_idx(ref_d.idx), slow=True))
    if peers.pykdtree is not None:
        rows.append(Row("pykdtree per frame + merge, direct", "32 nearest, r(|dt|)",
                        lambda: _kd_spatiotemporal(pn, tn, cn, ctn, radii, K), peer=True, check=_same_sets(ref_d.idx[0], ref_d.count[0])))
        rows.append(Row("pykdtree per frame + merge, chained", "32 nearest, r(|dt|)",
                        lambda: _kd_spatiotemporal(pn, tn, chn, ctn, radii, K), peer=True, check=_same_sets(ref_c.idx[0], ref_c.count[0])))
        rows.append(Row("(pykdtree, one query at max r: a lower bound, not the same set)", "32 nearest in max r",
                        lambda: _kd_ball(peers.pykdtree.KDTree, pn, cn, max(radii), K, len(pn))))
    return f"Spatiotemporal ball query: {T} frames x {n} points, {S} centres, radii {[round(x, 4) for x in radii]}", rows


def _knn_group(gen, peers: _Peers, quick: bool) -> tuple[str, list[Row]]:
    pts = _slab(gen, N)
    coarse = ops.gather(pts, ops.farthest_point_sample(pts, S))
    query = _slab(gen, N)
    ref = ops.knn(query, coarse, 3)
    qn, cn = query[0].numpy(), coarse[0].numpy()

    def rows_equal(out) -> str:
        return f"{100.0 * (torch.from_numpy(out[1].astype(np.int64)) == ref.idx[0]).all(1).double().mean():.2f}% rows equal"

    rows = [Row("meteornet numba", "exact 3-NN", lambda: ops.knn(query, coarse, 3))]
    if not quick:
        rows.append(Row("meteornet torch (CUDA path, on CPU)", "exact 3-NN", lambda: ops.knn(query, coarse, 3, backend="torch"),
                        check=_exact_idx(ref.idx), slow=True))
    if peers.pykdtree is not None:
        rows.append(Row("pykdtree query(k=3)", "exact 3-NN", lambda: peers.pykdtree.KDTree(cn).query(qn, k=3), peer=True, check=rows_equal))
    if peers.scipy_spatial is not None:
        rows.append(Row("scipy cKDTree query(k=3, workers=-1)", "exact 3-NN",
                        lambda: peers.scipy_spatial.cKDTree(cn).query(qn, k=3, workers=-1), peer=True, check=rows_equal))
    if peers.torch_cluster is not None:
        rows.append(Row("torch-cluster knn", "exact 3-NN", lambda: peers.torch_cluster.knn(coarse[0], query[0], 3), peer=True))
    if peers.o3d_ml is not None:
        knn_layer = peers.o3d_ml.layers.KNNSearch(return_distances=True)
        rows.append(Row("open3d.ml KNNSearch", "exact 3-NN", lambda: knn_layer(coarse[0], query[0], 3), peer=True))
    return f"kNN: {N} queries, {S} points, k=3", rows


def _idw_group(gen, peers: _Peers, quick: bool) -> tuple[str, list[Row]]:
    pts = _slab(gen, N)
    coarse = ops.gather(pts, ops.farthest_point_sample(pts, S))
    query = _slab(gen, N)
    values = torch.randn(1, S, 128, generator=gen)
    qn, cn, vn = query[0].numpy(), coarse[0].numpy(), values[0].numpy()
    ref = ops.idw_interpolate(query, coarse, values, 3)

    def kd_idw():
        d, i = peers.pykdtree.KDTree(cn).query(qn, k=3)
        w = 1.0 / np.maximum(d.astype(np.float32) ** 2, 1e-10)
        w /= w.sum(1, keepdims=True)
        return np.einsum("mk,mkc->mc", w, vn[i.astype(np.int64)])

    rows = [Row("meteornet idw_interpolate (numba kNN + embedding_bag)", "k=3, p=2", lambda: ops.idw_interpolate(query, coarse, values, 3))]
    if peers.pykdtree is not None:
        rows.append(Row("pykdtree + NumPy weighted sum", "k=3, p=2", kd_idw, peer=True,
                        check=lambda out: f"max abs diff {float(np.abs(out - ref[0].numpy()).max()):.1e}"))
    return f"IDW interpolation (feature propagation): {N} queries, {S} points, 128 channels", rows


def suite(quick: bool = False, seed: int = 0) -> list[tuple[str, list[Row]]]:
    gen = torch.Generator().manual_seed(seed)
    peers = _Peers()
    return [
        _fps_group(gen, peers, 1, quick),
        _fps_group(gen, peers, 4, quick),
        _ball_group(gen, peers, quick),
        _st_group(gen, peers, 2, [R, 1.05 * R], quick),
        _st_group(gen, peers, 3, [R, 1.05 * R, 1.1 * R], quick),
        _knn_group(gen, peers, quick),
        _idw_group(gen, peers, quick),
    ]
