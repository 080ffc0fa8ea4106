"""Triton GPU kernels behind :mod:`meteornet.ops` (the ``"triton"`` backend).

Imported only when a kernel is launched (``triton`` is the optional ``[gpu]`` extra). On
CPU tensors they run under Triton's interpreter (``TRITON_INTERPRET=1``), which is how the
test suite checks them on machines without a GPU.

Floating-point contract, as the CPU kernels: every squared distance is
``dx*dx + dy*dy + dz*dz`` in float32, in this order, and the kernels are launched with
``enable_fp_fusion=False`` so that no multiply-add is contracted into an FMA. Inside / outside
decisions and orderings are therefore those of the pure-PyTorch references, bit for bit,
ties included.

Kernels:

* ``_fps_kernel``: one program per cloud, the whole sampling loop inside the kernel. Clouds of
  up to ``FPS_COORDS_RESIDENT_MAX`` points keep coordinates and distances in registers for all
  iterations, up to ``FPS_RESIDENT_MAX`` the distances only (the coordinates are read again
  each iteration, from L1 / L2: holding them too would spill); larger clouds stream them in blocks with the distances in a scratch buffer. A tie
  goes to the smaller index; the lexicographic rule runs the same kernel on the cloud sorted
  lexicographically (no rank array held per point).
* ``_select_kernel``: one program per query row, a scan of the candidates in blocks that keeps
  the ``K`` smallest keys ``(squared distance bits << 32) | index`` (nearest mode and kNN) or
  ``index`` (first mode) by sorting; a block none of whose candidates beats the current
  ``K``-th key is skipped. Ball query (per-pair radius ``r[|t_j - t_i|]``, optional query
  position per frame) and kNN (every valid point a candidate) share it.
"""

from __future__ import annotations

import triton
import triton.language as tl

#: clouds of at most this many points are sampled with their running distances in registers
FPS_RESIDENT_MAX = 16384
#: ... and, up to this many, their coordinates too (4 live float32 per point; above it they would
#: take an SM's whole register file and spill, so the coordinates are read again each iteration)
FPS_COORDS_RESIDENT_MAX = 8192
#: candidates per block of the selection scan
SELECT_BLOCK = 256
#: launch options of every kernel: no multiply-add contracted into an FMA (see module doc)
_LAUNCH = {"enable_fp_fusion": False}


@triton.jit
def _load_xyz(base, offs, mask):
    """x, y, z of the points ``offs`` of a (N, 3) array at ``base`` (0 where masked)."""
    return (tl.load(base + offs * 3 + 0, mask=mask, other=0.0), tl.load(base + offs * 3 + 1, mask=mask, other=0.0),
            tl.load(base + offs * 3 + 2, mask=mask, other=0.0))


@triton.jit
def _load_point(base, i):
    """x, y, z of point ``i`` (a scalar index) of a (N, 3) array at ``base``."""
    return tl.load(base + i * 3 + 0), tl.load(base + i * 3 + 1), tl.load(base + i * 3 + 2)


@triton.jit
def _sqdist(px, py, pz, qx, qy, qz):
    """The one squared-distance formula of the ops: x, then y, then z terms, summed in order."""
    dx = px - qx
    dy = py - qy
    dz = pz - qz
    return dx * dx + dy * dy + dz * dz


@triton.jit
def _fps_kernel(xyz_ptr, lens_ptr, starts_ptr, scratch_ptr, out_ptr, N, npoint,
                RESIDENT: tl.constexpr, BLOCK: tl.constexpr, RELOAD: tl.constexpr):
    b = tl.program_id(0).to(tl.int64)
    n = tl.load(lens_ptr + b).to(tl.int32)
    cur = tl.load(starts_ptr + b).to(tl.int32)
    base = xyz_ptr + b * N * 3
    tl.store(out_ptr + b * npoint, cur.to(tl.int64))
    if RESIDENT:
        offs = tl.arange(0, BLOCK)
        m = offs < n
        px, py, pz = _load_xyz(base, offs, m)
        dist = tl.where(m, float("inf"), -float("inf"))
        for i in range(1, npoint):
            cx, cy, cz = _load_point(base, cur)
            if RELOAD:  # only the distances live in registers; the coordinates come from L1 / L2
                px, py, pz = _load_xyz(base, offs, m)
            dist = tl.minimum(dist, _sqdist(px, py, pz, cx, cy, cz))
            cur = tl.argmax(dist, 0, tie_break_left=True).to(tl.int32)
            tl.store(out_ptr + b * npoint + i, cur.to(tl.int64))
    else:
        sbase = scratch_ptr + b * N
        for i in range(1, npoint):
            cx, cy, cz = _load_point(base, cur)
            best_d = -float("inf")
            best_i = cur * 0
            for s in range(0, N, BLOCK):
                offs = s + tl.arange(0, BLOCK)
                m = offs < N
                px, py, pz = _load_xyz(base, offs, m)
                old = tl.load(sbase + offs, mask=m, other=-float("inf"))
                d = tl.minimum(old, _sqdist(px, py, pz, cx, cy, cz))
                tl.store(sbase + offs, d, mask=m)
                cmax = tl.max(d, 0)
                j = tl.argmax(d, 0, tie_break_left=True).to(tl.int32)
                take = cmax > best_d  # ties: the earlier block, i.e. the smaller index
                best_i = tl.where(take, s + j, best_i)
                best_d = tl.where(take, cmax, best_d)
            cur = best_i
            tl.store(out_ptr + b * npoint + i, cur.to(tl.int64))


@triton.jit
def _first_row(x, R: tl.constexpr, K: tl.constexpr):
    """x (R * K,) -> its first K elements (R * K viewed as R rows of K)."""
    x2 = tl.reshape(x, (R, K))
    row = tl.arange(0, R)[:, None]
    return tl.sum(tl.where(row == 0, x2, 0), axis=0)


@triton.jit
def _select_kernel(q_ptr, qt_ptr, qlen_ptr, p_ptr, pt_ptr, plen_ptr, r2_ptr, out_idx_ptr, out_cnt_ptr,
                   M, N, Q, R, K,
                   BALL: tl.constexpr, NEAREST: tl.constexpr, MULTI: tl.constexpr,
                   KP: tl.constexpr, BLOCK: tl.constexpr):
    row = tl.program_id(0).to(tl.int64)  # b * M + i
    b = row // M
    i = row % M
    qlen = tl.load(qlen_ptr + b)
    n = tl.load(plen_ptr + b)
    NOKEY: tl.constexpr = 9223372036854775807
    top = tl.full((KP,), NOKEY, tl.int64)
    cnt = (n * 0).to(tl.int64)
    if i < qlen:
        if BALL:
            qt = tl.load(qt_ptr + row)
        qbase = q_ptr + row * Q * 3
        qx, qy, qz = _load_point(qbase, 0)
        pbase = p_ptr + b * N * 3
        for s in range(0, N, BLOCK):
            offs = s + tl.arange(0, BLOCK)
            valid = offs < n
            px, py, pz = _load_xyz(pbase, offs, valid)
            if BALL:
                t = tl.load(pt_ptr + b * N + offs, mask=valid, other=0)
            if MULTI:  # the query's position in each candidate's frame (ball queries only)
                tx, ty, tz = _load_xyz(qbase, t, valid)
                d2 = _sqdist(px, py, pz, tx, ty, tz)
            else:
                d2 = _sqdist(px, py, pz, qx, qy, qz)
            inside = valid
            if BALL:
                dt = tl.abs(t - qt)
                r2 = tl.load(r2_ptr + tl.minimum(dt, R - 1), mask=valid, other=0.0)
                inside = valid & (dt < R) & (d2 < r2)
            cnt += tl.sum(inside.to(tl.int64), 0)
            if NEAREST:
                key = (d2.to(tl.int32, bitcast=True).to(tl.int64) << 32) | offs.to(tl.int64)
            else:
                key = offs.to(tl.int64)
            key = tl.where(inside, key, NOKEY)
            kth = tl.max(top, 0)
            if tl.sum((key < kth).to(tl.int32), 0) > 0:
                srt = tl.sort(key, 0)
                head = _first_row(srt, BLOCK // KP, KP)
                both = tl.reshape(tl.join(top, head), (2 * KP,))
                top = _first_row(tl.sort(both, 0), 2, KP)
    slot = tl.arange(0, KP)
    idx = (top & 0xFFFFFFFF).to(tl.int64)
    cnt = tl.minimum(cnt, K)
    first = tl.sum(tl.where(slot == 0, idx, 0), 0)
    first = tl.where(cnt > 0, first, 0)
    idx = tl.where(slot < cnt, idx, first)
    tl.store(out_idx_ptr + row * K + slot, idx, mask=slot < K)
    tl.store(out_cnt_ptr + row, cnt)


def fps_launch(n: int) -> tuple[bool, bool, int, int]:
    """(RESIDENT, RELOAD, BLOCK, num_warps) of the FPS kernel for clouds of ``n`` points."""
    resident = n <= FPS_RESIDENT_MAX
    block = triton.next_power_of_2(max(n, 16)) if resident else 1024
    reload = resident and block > FPS_COORDS_RESIDENT_MAX
    return resident, reload, block, 4 if block <= 2048 else (8 if block <= 4096 else 16)


def select_launch(k: int, n: int) -> tuple[int, int, int]:
    """(KP, BLOCK, num_warps) of the selection kernel for ``k`` neighbours among ``n`` points."""
    kp = triton.next_power_of_2(max(k, 1))
    return kp, max(kp, min(SELECT_BLOCK, triton.next_power_of_2(max(n, 1)))), 4


def fps(xyz, lens, starts, npoint: int):
    """xyz (B, N, 3) float32 contiguous, the valid points first; lens, starts (B,) int64.
    Returns (B, npoint) int64; a tie of distances goes to the smaller index (the
    lexicographic rule is this one on the cloud sorted lexicographically: see
    :func:`meteornet.ops.sampling._fps_triton`)."""
    import torch

    B, N, _ = xyz.shape
    out = torch.zeros((B, npoint), dtype=torch.long, device=xyz.device)
    resident, reload, block, warps = fps_launch(N)
    scratch = xyz.new_empty((1,)) if resident else torch.where(
        torch.arange(N, device=xyz.device) < lens.view(B, 1), float("inf"), -float("inf")).to(torch.float32).contiguous()
    _fps_kernel[(B,)](xyz, lens, starts, scratch, out, N, npoint, RESIDENT=resident, RELOAD=reload,
                      BLOCK=block, num_warps=warps, **_LAUNCH)
    return out


def select(query, qtime, qlen, points, ptime, plen, r2, k: int, *, ball: bool, nearest: bool):
    """The k smallest keys per query row (see module doc). query (B, M, Q, 3) float32,
    qtime (B, M) int64, points (B, N, 3) float32, ptime (B, N) int64, qlen / plen (B,) int64,
    r2 (R,) float32 squared radii (ball only). Returns idx (B, M, k) int64 (slots past the
    count repeat slot 0; rows without a neighbour and padded rows: 0) and count (B, M) int64
    (the number inside the ball, at most k; for kNN min(k, valid points))."""
    import torch

    B, M, Q, _ = query.shape
    N = points.shape[1]
    kp, block, warps = select_launch(k, N)
    idx = torch.empty((B, M, k), dtype=torch.long, device=points.device)
    cnt = torch.empty((B, M), dtype=torch.long, device=points.device)
    if B * M == 0:
        return idx, cnt
    R = int(r2.shape[0])
    _select_kernel[(B * M,)](query, qtime, qlen, points, ptime, plen, r2, idx, cnt, M, N, Q, R, k,
                             BALL=ball, NEAREST=nearest, MULTI=ball and Q > 1, KP=kp, BLOCK=block,
                             num_warps=warps, **_LAUNCH)
    return idx, cnt
