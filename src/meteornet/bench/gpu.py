"""GPU side-by-side timing of the ops (``meteornet bench ops --device cuda``).

Per op, in one process and round-robin: the Triton kernels (``backend="triton"``), the
pure-PyTorch path (``backend="torch"``, the CUDA path before the kernels) and PyTorch3D /
torch-cluster where they are installed; every call is followed by
``torch.cuda.synchronize()``. Each meteornet row is checked against the CPU kernels'
result (indices identical). ``--device cpu`` with ``TRITON_INTERPRET=1`` runs the same
table at a tiny size under Triton's interpreter: a rehearsal of the script, not a timing.

Sizes: MeteorNet-seg's (FPS 16,384 -> 2,048, ball query of 2,048 centres in 16,384 points
with k 32, a 2-frame spatiotemporal query, kNN of 16,384 queries among 2,048 points, k 3)
and torch-fps's anchor (32 clouds, 2,048 -> 256).
"""

from __future__ import annotations

import time

import torch

from .. import ops
from .common import R, Row, _optional, _slab, render


def _synced(fn, device: torch.device):
    if device.type != "cuda":
        return fn

    def run():
        out = fn()
        torch.cuda.synchronize(device)
        return out

    return run


def _check_equal(ref):
    def check(out):
        got = getattr(out, "idx", out)
        return "identical" if torch.equal(got.cpu(), getattr(ref, "idx", ref)) else "DIFFERS"

    return check


def gpu_suite(device: torch.device, tiny: bool = False) -> list[tuple[str, list[Row]]]:
    gen = torch.Generator().manual_seed(0)
    N, S, K = (64, 8, 8) if tiny else (16384, 2048, 32)
    radius = 0.3 if tiny else R
    p3d = _optional("pytorch3d.ops")
    tc = _optional("torch_cluster")
    groups = []

    kinds = ["triton", "torch"]
    # FPS, one big cloud and a batch of small ones
    for B, n, s in ((1, N, S), (2, 32, 8) if tiny else (32, 2048, 256)):
        xyz_cpu = torch.cat([_slab(gen, n) for _ in range(B)])
        xyz = xyz_cpu.to(device)
        ref = ops.farthest_point_sample(xyz_cpu, s, start="first", backend="numba")
        rows = [Row(f"meteornet {k}", "exact, start 0",
                    _synced(lambda k=k, xyz=xyz, s=s: ops.farthest_point_sample(xyz, s, start="first", backend=k), device),
                    check=_check_equal(ref)) for k in kinds]
        if p3d is not None:
            rows.append(Row("pytorch3d sample_farthest_points", "exact, start 0",
                            _synced(lambda xyz=xyz, s=s: p3d.sample_farthest_points(xyz, K=s, random_start_point=False)[1], device),
                            peer=True, check=_check_equal(ref)))
        if tc is not None:
            flat, batch = xyz.reshape(-1, 3), torch.arange(B, device=device).repeat_interleave(n)
            rows.append(Row("torch-cluster fps", "exact, start 0",
                            _synced(lambda flat=flat, batch=batch, r=s / n: tc.fps(flat, batch, ratio=r, random_start=False),
                                    device), peer=True))
        groups.append((f"FPS {n} -> {s}, B={B}", rows))
    # ball query
    pts_cpu = _slab(gen, N)
    cen_cpu = ops.gather(pts_cpu, ops.farthest_point_sample(pts_cpu, S))
    pts, cen = pts_cpu.to(device), cen_cpu.to(device)
    ref = ops.ball_query(cen_cpu, pts_cpu, radius, K)
    rows = [Row(f"meteornet {k}", "k nearest in the ball",
                _synced(lambda k=k: ops.ball_query(cen, pts, radius, K, backend=k), device), check=_check_equal(ref))
            for k in kinds]
    if p3d is not None:
        rows.append(Row("pytorch3d ball_query", "k first in the ball (other set)",
                        _synced(lambda: p3d.ball_query(cen, pts, K=K, radius=radius), device), peer=True))
    if tc is not None:
        rows.append(Row("torch-cluster radius", "k in the ball (other set)",
                        _synced(lambda: tc.radius(pts[0], cen[0], radius, max_num_neighbors=K), device), peer=True))
    groups.append((f"ball query {S} x {N}, k {K}", rows))
    # spatiotemporal, 2 frames
    frame_cpu = torch.arange(2).repeat_interleave(N // 2).unsqueeze(0)
    frame = frame_cpu.to(device)
    ctime_cpu = ops.gather(frame_cpu, ops.farthest_point_sample(pts_cpu, S))
    ctime = ctime_cpu.to(device)
    radii = [radius, 1.05 * radius]
    ref = ops.spatiotemporal_ball_query(cen_cpu, pts_cpu, radii, K, query_time=ctime_cpu, point_time=frame_cpu)
    rows = [Row(f"meteornet {k}", "k nearest, radius per |dt|",
                _synced(lambda k=k: ops.spatiotemporal_ball_query(cen, pts, radii, K, query_time=ctime, point_time=frame,
                                                                  backend=k), device), check=_check_equal(ref))
            for k in kinds]
    groups.append((f"spatiotemporal ball query, 2 frames, {S} x {N}, k {K}", rows))
    # kNN (feature propagation)
    ref = ops.knn(pts_cpu, cen_cpu, 3)
    rows = [Row(f"meteornet {k}", "exact, ties by index",
                _synced(lambda k=k: ops.knn(pts, cen, 3, backend=k), device), check=_check_equal(ref)) for k in kinds]
    if p3d is not None:
        rows.append(Row("pytorch3d knn_points", "exact", _synced(lambda: p3d.knn_points(pts, cen, K=3), device), peer=True))
    if tc is not None:
        rows.append(Row("torch-cluster knn", "exact", _synced(lambda: tc.knn(cen[0], pts[0], 3), device), peer=True))
    groups.append((f"kNN {N} -> {S}, k 3", rows))
    return groups


def run(device: torch.device, repeats: int, tiny: bool) -> list[str]:
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU, Triton interpreter"
    print(f"torch {torch.__version__}, {where}; medians of >= {repeats} round-robin calls", flush=True)
    tables = []
    for title, rows in gpu_suite(device, tiny):
        for r in rows:
            out = r.fn()
            r.status = r.check(out) if r.check else ""
        for _ in range(repeats):
            for r in rows:
                t0 = time.perf_counter()
                r.fn()
                r.times.append(time.perf_counter() - t0)
        table = render(title, rows)
        print(table + "\n", flush=True)
        tables.append(table)
    return tables
