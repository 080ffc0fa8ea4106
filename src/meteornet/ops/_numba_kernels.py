"""Numba CPU kernels behind :mod:`meteornet.ops` (the ``"numba"`` backend).

All kernels work on NumPy views of contiguous CPU tensors (no copy), one cloud at a
time, and parallelise over query blocks (``prange``) or over the batch. They are
compiled on first use and cached on disk (``cache=True``), so the JIT cost is paid
once per machine, not once per process.

Floating-point contract: every squared distance is computed as
``dx*dx + dy*dy + dz*dz`` in the input precision, in this order and without FMA
contraction (no ``fastmath``), which is exactly what the pure-PyTorch references
compute. Kernel and reference therefore agree bit for bit, including on ties.

Kernels:

* ``fps_batch``: exact farthest point sampling, accelerated by spatial blocks
  (Morton-ordered chunks with bounding boxes; a block is skipped when no point in it
  can be closer to the new sample than its current distance). The selected sequence is
  identical to the naive O(N * npoint) loop.
* ``ball_query_cloud``: uniform-grid radius search with a per-pair radius
  ``r[|t_j - t_i|]`` and optional per-frame query positions; keeps the ``nsample``
  nearest (ties by index) or the ``nsample`` first (smallest indices).
* ``knn_cloud``: uniform-grid k-nearest-neighbour search by rings of cells.
"""

from __future__ import annotations

import math
import warnings

import numba as nb
import numpy as np
from numba.core.errors import NumbaPerformanceWarning

from ._backend import threading_layer

# The threading layer, chosen before any kernel of this module runs (Numba fixes it at its
# first launch; even the serial twins, compiled with parallel=True, launch it). A user's
# NUMBA_THREADING_LAYER wins. See _backend's module doc for why.
nb.config.THREADING_LAYER = threading_layer()

_JIT = dict(cache=True, nogil=True)
# "parallel=True but nothing to parallelise" is intended for the serial twins below (the
# message names the file; the same warning about any other code still shows)
warnings.filterwarnings(
    "ignore",
    message=r"(?s).*no transformation for parallel execution was possible.*_numba_kernels\.py",
    category=NumbaPerformanceWarning,
)
_JIT_PAR = dict(cache=True, nogil=True, parallel=True)

#: points per FPS block and blocks per group (fastest of 16/32/64 x 8/16/32 measured
#: at 16384 -> 2048, slab and cube clouds).
FPS_BLOCK = 32
FPS_GROUP = 16
#: queries per parallel task in the grid searches.
QUERY_BLOCK = 64


# --------------------------------------------------------------------------- helpers


@nb.njit(**_JIT)
def _part1by2(v):
    v &= 0x3FF
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    v = (v | (v << 2)) & 0x09249249
    return v


@nb.njit(**_JIT)
def _bbox(xyz, n):
    lo = np.empty(3, dtype=np.float64)
    hi = np.empty(3, dtype=np.float64)
    for a in range(3):
        lo[a] = np.inf
        hi[a] = -np.inf
    for i in range(n):
        for a in range(3):
            v = xyz[i, a]
            lo[a] = min(lo[a], v)
            hi[a] = max(hi[a], v)
    if n == 0:
        for a in range(3):
            lo[a] = 0.0
            hi[a] = 0.0
    return lo, hi


@nb.njit(**_JIT)
def _morton_order(xyz, n):
    """Indices of the first ``n`` points sorted by 30-bit Morton code."""
    lo, hi = _bbox(xyz, n)
    scale = np.empty(3, dtype=np.float64)
    for a in range(3):
        ext = hi[a] - lo[a]
        scale[a] = 1023.0 / ext if ext > 0 else 0.0
    codes = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = 0
        for a in range(3):
            q = int((xyz[i, a] - lo[a]) * scale[a])
            q = min(q, 1023)
            c |= _part1by2(q) << a
        codes[i] = c
    # LSD radix sort of the 30-bit codes, 3 passes of 10 bits (stable, O(n))
    perm = np.arange(n)
    tmp = np.empty(n, dtype=np.int64)
    count = np.empty(1025, dtype=np.int64)
    for shift in (0, 10, 20):
        count[:] = 0
        for i in range(n):
            count[((codes[perm[i]] >> shift) & 1023) + 1] += 1
        for r in range(1024):
            count[r + 1] += count[r]
        for i in range(n):
            j = perm[i]
            r = (codes[j] >> shift) & 1023
            tmp[count[r]] = j
            count[r] += 1
        perm, tmp = tmp, perm
    return perm


@nb.njit(inline="always")
def _before(xyz, i, j, lex):
    """Tie-break order of original indices ``i`` and ``j``: index order, or
    lexicographic (x, y, z) order then index when ``lex``."""
    if j < 0:
        return True
    if lex:
        for a in range(3):
            u = xyz[i, a]
            v = xyz[j, a]
            if u < v:
                return True
            if u > v:
                return False
    return i < j


@nb.njit(**_JIT)
def lexmin_index(xyz, n):
    """Index of the lexicographically smallest of the first ``n`` points."""
    best = 0
    for i in range(1, n):
        if _before(xyz, i, best, True):
            best = i
    return best


# --------------------------------------------------------------------------- FPS

# max() is associative and exact, so reassociating it (to vectorise) cannot change a
# result; these flags are confined to the reductions below, never to distance sums.
_FM_MAX = {"nnan", "ninf", "reassoc", "nsz"}


@nb.njit(fastmath=_FM_MAX, **_JIT)
def _max_range(a, s, e):
    m = a[s]
    for k in range(s + 1, e):
        m = max(m, a[k])
    return m


@nb.njit(inline="always")
def _argbest(vals, args, s, e, best, xyz, order, lex, direct):
    """Among k in [s, e) with vals[k] == best, the winner of the tie-break order;
    returns k itself (``direct``) or args[k]."""
    bk = -1
    for k in range(s, e):
        if vals[k] == best:
            j = k if direct else args[k]
            if bk < 0 or _before(xyz, order[j], order[bk], lex):
                bk = j
    return bk


@nb.njit(inline="always")
def _box_lb(box, b, cx, cy, cz, zero):
    """Squared distance from (cx, cy, cz) to box b: never more than the identically
    rounded squared distance to any point inside the box."""
    dx = max(max(box[0, b] - cx, cx - box[1, b]), zero)
    dy = max(max(box[2, b] - cy, cy - box[3, b]), zero)
    dz = max(max(box[4, b] - cz, cz - box[5, b]), zero)
    return dx * dx + dy * dy + dz * dz


@nb.njit(**_JIT)
def _fps_cloud(xyz, n, npoint, start, lex, out):
    """Exact FPS of the first n points of xyz (N, 3) into out[:npoint].

    Points are put in Morton order and cut into blocks of FPS_BLOCK, blocks into
    groups of FPS_GROUP; each block and group keeps its bounding box and the largest
    current distance in it (and where). A new sample only updates the blocks whose box
    is closer to it than their largest distance: all others cannot change. The
    arg-max follows the same tie-break as the naive loop, so the result is identical.
    """
    bs = FPS_BLOCK
    gs = FPS_GROUP
    nblk = (n + bs - 1) // bs
    ngrp = (nblk + gs - 1) // gs
    order = _morton_order(xyz, n)
    dt = xyz.dtype
    sx = np.empty(n, dtype=dt)
    sy = np.empty(n, dtype=dt)
    sz = np.empty(n, dtype=dt)
    for k in range(n):
        i = order[k]
        sx[k] = xyz[i, 0]
        sy[k] = xyz[i, 1]
        sz[k] = xyz[i, 2]
    mind = np.full(n, np.inf, dtype=dt)
    box = np.empty((6, nblk), dtype=dt)  # x0, x1, y0, y1, z0, z1
    gbox = np.empty((6, ngrp), dtype=dt)
    bval = np.full(nblk, np.inf, dtype=dt)
    barg = np.zeros(nblk, dtype=np.int64)
    gval = np.full(ngrp, np.inf, dtype=dt)
    garg = np.zeros(ngrp, dtype=np.int64)
    for b in range(nblk):
        s = b * bs
        e = min(s + bs, n)
        box[0, b] = box[1, b] = sx[s]
        box[2, b] = box[3, b] = sy[s]
        box[4, b] = box[5, b] = sz[s]
        for k in range(s + 1, e):
            box[0, b] = min(box[0, b], sx[k])
            box[1, b] = max(box[1, b], sx[k])
            box[2, b] = min(box[2, b], sy[k])
            box[3, b] = max(box[3, b], sy[k])
            box[4, b] = min(box[4, b], sz[k])
            box[5, b] = max(box[5, b], sz[k])
    for g in range(ngrp):
        b0 = g * gs
        b1 = min(b0 + gs, nblk)
        for a in range(0, 6, 2):
            gbox[a, g] = box[a, b0]
            gbox[a + 1, g] = box[a + 1, b0]
            for b in range(b0 + 1, b1):
                gbox[a, g] = min(gbox[a, g], box[a, b])
                gbox[a + 1, g] = max(gbox[a + 1, g], box[a + 1, b])
    zero = xyz[start, 0] - xyz[start, 0]
    cur = start
    out[0] = cur
    cx = xyz[cur, 0]
    cy = xyz[cur, 1]
    cz = xyz[cur, 2]
    for it in range(1, npoint):
        for g in range(ngrp):
            if _box_lb(gbox, g, cx, cy, cz, zero) >= gval[g]:
                continue
            b0 = g * gs
            b1 = min(b0 + gs, nblk)
            for b in range(b0, b1):
                if _box_lb(box, b, cx, cy, cz, zero) >= bval[b]:
                    continue
                s = b * bs
                e = min(s + bs, n)
                for k in range(s, e):
                    ex = sx[k] - cx
                    ey = sy[k] - cy
                    ez = sz[k] - cz
                    mind[k] = min(mind[k], ex * ex + ey * ey + ez * ez)
                best = _max_range(mind, s, e)
                bval[b] = best
                barg[b] = _argbest(mind, barg, s, e, best, xyz, order, lex, True)
            best = _max_range(bval, b0, b1)
            gval[g] = best
            garg[g] = _argbest(bval, barg, b0, b1, best, xyz, order, lex, False)
        best = _max_range(gval, 0, ngrp)
        bk = _argbest(gval, garg, 0, ngrp, best, xyz, order, lex, False)
        cur = order[bk]
        out[it] = cur
        cx = sx[bk]
        cy = sy[bk]
        cz = sz[bk]


@nb.njit(**_JIT)
def fps_one(xyz, n, npoint, start, lex, out):
    """One cloud, no thread pool (cheaper to launch than ``fps_batch`` for B == 1)."""
    if start < 0:
        start = lexmin_index(xyz, n)
    _fps_cloud(xyz, n, npoint, start, lex, out)


@nb.njit(**_JIT_PAR)
def fps_batch(xyz, lengths, npoints, starts, lex, out):
    """xyz (B, N, 3); lengths, npoints, starts (B,) int64; out (B, npoint) int64.

    Cloud ``b`` samples ``npoints[b] <= lengths[b]`` points into ``out[b, :npoints[b]]``;
    ``starts[b] < 0`` means "lexicographically smallest point"."""
    for b in nb.prange(xyz.shape[0]):
        n = lengths[b]
        s = starts[b]
        if s < 0:
            s = lexmin_index(xyz[b], n)
        _fps_cloud(xyz[b], n, npoints[b], s, lex, out[b])


@nb.njit(**_JIT)
def fps_batch_serial(xyz, lengths, npoints, starts, lex, out):
    """``fps_batch`` on the calling thread only (see ``_backend.use_parallel``)."""
    for b in range(xyz.shape[0]):
        fps_one(xyz[b], lengths[b], npoints[b], starts[b], lex, out[b])


# --------------------------------------------------------------------------- uniform grid


@nb.njit(**_JIT)
def _grid_dims(lo, hi, cell, max_cells, nframes):
    """Cell size (>= ``cell``) and per-axis cell counts so that the grid has at most
    ``max_cells`` cells over ``nframes`` frames."""
    s = cell
    dims = np.empty(3, dtype=np.int64)
    for _ in range(200):
        total = nframes
        for a in range(3):
            d = int(math.floor((hi[a] - lo[a]) / s)) + 1
            d = max(d, 1)
            dims[a] = d
            total *= d
        if total <= max_cells:
            break
        s *= 1.25
    return s, dims


@nb.njit(**_JIT)
def _build_grid(xyz, ptime, n, nframes, s, lo, dims):
    """Counting sort of the first ``n`` points by cell (frame-major, z fastest).

    Returns ``start`` (ncell + 1), and the points' ids and coordinates in cell order;
    within a cell ids ascend."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    ncell = nframes * nx * ny * nz
    cid = np.empty(n, dtype=np.int64)
    count = np.zeros(ncell + 1, dtype=np.int64)
    inv = 1.0 / s
    for i in range(n):
        ix = min(int((xyz[i, 0] - lo[0]) * inv), nx - 1)
        iy = min(int((xyz[i, 1] - lo[1]) * inv), ny - 1)
        iz = min(int((xyz[i, 2] - lo[2]) * inv), nz - 1)
        c = ((ptime[i] * nx + ix) * ny + iy) * nz + iz
        cid[i] = c
        count[c + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    start = count.copy()
    fill = count[:ncell].copy()
    ids = np.empty(n, dtype=np.int64)
    dt = xyz.dtype
    sx = np.empty(n, dtype=dt)
    sy = np.empty(n, dtype=dt)
    sz = np.empty(n, dtype=dt)
    for i in range(n):
        k = fill[cid[i]]
        fill[cid[i]] = k + 1
        ids[k] = i
        sx[k] = xyz[i, 0]
        sy[k] = xyz[i, 1]
        sz[k] = xyz[i, 2]
    return start, ids, sx, sy, sz


@nb.njit(inline="always")
def _cell_range(q, lo, inv, d):
    """Cells [c0, c1] within one cell of coordinate ``q`` (empty when c0 > c1)."""
    f = (q - lo) * inv
    if f < -2.0:
        return 0, -1
    if f > d + 1.0:
        return 0, -1
    c = int(math.floor(f))
    return max(c - 1, 0), min(c + 1, d - 1)


@nb.njit(inline="always")
def _insert(bd, bi, cnt, k, d, i, by_dist):
    """Insert (d, i) into the ascending buffer (bd, bi) of capacity k; returns the count."""
    if cnt == k:
        if by_dist:
            if d > bd[k - 1] or (d == bd[k - 1] and i > bi[k - 1]):
                return cnt
        elif i > bi[k - 1]:
            return cnt
        pos = k - 1
    else:
        pos = cnt
        cnt += 1
    while pos > 0:
        if by_dist:
            if bd[pos - 1] < d or (bd[pos - 1] == d and bi[pos - 1] < i):
                break
        elif bi[pos - 1] < i:
            break
        bd[pos] = bd[pos - 1]
        bi[pos] = bi[pos - 1]
        pos -= 1
    bd[pos] = d
    bi[pos] = i
    return cnt


# --------------------------------------------------------------------------- ball query


@nb.njit(**_JIT)
def _ball_grid(points, ptime, n, r2, max_cells):
    nframes = 1
    for i in range(n):
        nframes = max(nframes, ptime[i] + 1)
    rmax2 = r2[0]
    for a in range(r2.shape[0]):
        rmax2 = max(rmax2, r2[a])
    lo, hi = _bbox(points, n)
    # margin: a pair at distance ~r must never be two cells apart after rounding
    cell = math.sqrt(rmax2) * (1.0 + 1e-5) if rmax2 > 0 else 1.0
    # never fewer than ~1 point per cell on average: a finer grid only adds empty cells
    ext = max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
    cell = max(cell, ext * 1e-6, 1e-30)
    s, dims = _grid_dims(lo, hi, cell, max_cells, nframes)
    start, ids, sx, sy, sz = _build_grid(points, ptime, n, nframes, s, lo, dims)
    return nframes, lo, s, dims, start, ids, sx, sy, sz


@nb.njit(inline="always")
def _ball_block(blk, points, ptime, n, queries, qtime, m, r2, nsample, by_dist, grid, out_idx, out_d2, out_cnt):
    """Queries of block ``blk`` (QUERY_BLOCK of them) against the grid."""
    nframes, lo, s, dims, start, ids, sx, sy, sz = grid
    nx, ny, nz = dims[0], dims[1], dims[2]
    inv = 1.0 / s
    nr = r2.shape[0]
    multi = queries.shape[1] > 1
    bd = np.empty(nsample, dtype=points.dtype)
    bi = np.empty(nsample, dtype=np.int64)
    for qi in range(blk * QUERY_BLOCK, min((blk + 1) * QUERY_BLOCK, out_idx.shape[0])):
        cnt = 0
        if qi < m and n > 0:
            t = qtime[qi]
            f0 = max(t - nr + 1, 0)
            f1 = min(t + nr - 1, nframes - 1)
            for f in range(f0, f1 + 1):
                rr = r2[abs(f - t)]
                qrow = f if multi else 0
                qx = queries[qi, qrow, 0]
                qy = queries[qi, qrow, 1]
                qz = queries[qi, qrow, 2]
                x0, x1 = _cell_range(qx, lo[0], inv, nx)
                y0, y1 = _cell_range(qy, lo[1], inv, ny)
                z0, z1 = _cell_range(qz, lo[2], inv, nz)
                if x0 > x1 or y0 > y1 or z0 > z1:
                    continue
                for ix in range(x0, x1 + 1):
                    for iy in range(y0, y1 + 1):
                        base = ((f * nx + ix) * ny + iy) * nz
                        for k in range(start[base + z0], start[base + z1 + 1]):
                            ex = sx[k] - qx
                            ey = sy[k] - qy
                            ez = sz[k] - qz
                            d = ex * ex + ey * ey + ez * ez
                            if d < rr:
                                cnt = _insert(bd, bi, cnt, nsample, d, ids[k], by_dist)
        out_cnt[qi] = cnt
        for j in range(cnt):
            out_idx[qi, j] = bi[j]
            out_d2[qi, j] = bd[j]
        if cnt > 0:
            pad = bi[0]
            pd = bd[0]
        else:  # no neighbour: index 0, and its true distance
            pad = 0
            qrow = ptime[0] if multi else 0
            ex = points[0, 0] - queries[qi, qrow, 0]
            ey = points[0, 1] - queries[qi, qrow, 1]
            ez = points[0, 2] - queries[qi, qrow, 2]
            pd = ex * ex + ey * ey + ez * ez
        for j in range(cnt, nsample):
            out_idx[qi, j] = pad
            out_d2[qi, j] = pd




@nb.njit(**_JIT_PAR)
def ball_query_cloud(points, ptime, n, queries, qtime, m, r2, nsample, by_dist, max_cells, out_idx, out_d2, out_cnt):
    """Spatiotemporal ball query for one cloud.

    points (N, 3), ptime (N,) int64 frame of each point (all 0 for a plain query);
    queries (M, Q, 3): Q == 1 one position, Q == T one position per frame (chained);
    qtime (M,) int64; r2 (R,) squared radius per |dt| (|dt| >= R: never a neighbour);
    out_idx (M, nsample) int64, out_d2 (M, nsample) squared distances of out_idx,
    out_cnt (M,) int64. Only the first n points and m queries are used; rows >= m get
    count 0 and index 0.
    """
    grid = _ball_grid(points, ptime, n, r2, max_cells)
    for blk in nb.prange((out_idx.shape[0] + QUERY_BLOCK - 1) // QUERY_BLOCK):
        _ball_block(blk, points, ptime, n, queries, qtime, m, r2, nsample, by_dist, grid, out_idx, out_d2, out_cnt)


@nb.njit(**_JIT_PAR)  # no prange: serial, but the parallel pipeline compiles it 3x faster
def ball_query_cloud_serial(points, ptime, n, queries, qtime, m, r2, nsample, by_dist, max_cells, out_idx, out_d2, out_cnt):
    """``ball_query_cloud`` on the calling thread only (see ``_backend.use_parallel``)."""
    grid = _ball_grid(points, ptime, n, r2, max_cells)
    for blk in range((out_idx.shape[0] + QUERY_BLOCK - 1) // QUERY_BLOCK):
        _ball_block(blk, points, ptime, n, queries, qtime, m, r2, nsample, by_dist, grid, out_idx, out_d2, out_cnt)


# --------------------------------------------------------------------------- kNN


@nb.njit(inline="always")
def _clamp_cell(q, lo, inv, d):
    f = min(max((q - lo) * inv, -1.0), d + 0.0)
    return min(max(int(math.floor(f)), 0), d - 1)


@nb.njit(**_JIT)
def _knn_grid(points, n, per_cell, max_cells):
    lo, hi = _bbox(points, n)
    ext = np.empty(3, dtype=np.float64)
    emax = 0.0
    for a in range(3):
        ext[a] = hi[a] - lo[a]
        emax = max(emax, ext[a])
    # target ~per_cell points per cell; bisection on the cell size copes with flat or
    # degenerate clouds where the box volume says nothing
    target = max(n / per_cell, 1.0)
    if emax <= 0:
        s = 1.0
    else:
        slo = emax * 1e-7
        shi = emax * 2.0
        for _ in range(60):
            mid = math.sqrt(slo * shi)
            tot = 1.0
            for a in range(3):
                tot *= math.floor(ext[a] / mid) + 1
            if tot > target:
                slo = mid
            else:
                shi = mid
        s = shi
    s, dims = _grid_dims(lo, hi, s, max_cells, 1)
    ptime = np.zeros(n, dtype=np.int64)
    start, ids, sx, sy, sz = _build_grid(points, ptime, n, 1, s, lo, dims)
    return lo, s, dims, start, ids, sx, sy, sz


@nb.njit(inline="always")
def _knn_block(blk, points, queries, m, k, grid, out_idx, out_d2):
    lo, s, dims, start, ids, sx, sy, sz = grid
    nx, ny, nz = dims[0], dims[1], dims[2]
    inv = 1.0 / s
    lmax = max(nx, ny, nz)
    bd = np.empty(k, dtype=points.dtype)
    bi = np.empty(k, dtype=np.int64)
    for qi in range(blk * QUERY_BLOCK, min((blk + 1) * QUERY_BLOCK, out_idx.shape[0])):
        if qi >= m:
            ex = points[0, 0] - queries[qi, 0]
            ey = points[0, 1] - queries[qi, 1]
            ez = points[0, 2] - queries[qi, 2]
            for j in range(k):
                out_idx[qi, j] = 0
                out_d2[qi, j] = ex * ex + ey * ey + ez * ez
            continue
        qx = queries[qi, 0]
        qy = queries[qi, 1]
        qz = queries[qi, 2]
        q = (qx, qy, qz)
        c = (_clamp_cell(qx, lo[0], inv, nx), _clamp_cell(qy, lo[1], inv, ny), _clamp_cell(qz, lo[2], inv, nz))
        cnt = 0
        for L in range(lmax + 1):
            x0 = max(c[0] - L, 0)
            x1 = min(c[0] + L, nx - 1)
            y0 = max(c[1] - L, 0)
            y1 = min(c[1] + L, ny - 1)
            for ix in range(x0, x1 + 1):
                xedge = abs(ix - c[0]) == L
                for iy in range(y0, y1 + 1):
                    base = (ix * ny + iy) * nz
                    if xedge or abs(iy - c[1]) == L:
                        za = max(c[2] - L, 0)
                        zb = min(c[2] + L, nz - 1)
                        for kk in range(start[base + za], start[base + zb + 1]):
                            ex = sx[kk] - qx
                            ey = sy[kk] - qy
                            ez = sz[kk] - qz
                            cnt = _insert(bd, bi, cnt, k, ex * ex + ey * ey + ez * ez, ids[kk], True)
                    else:
                        for iz in (c[2] - L, c[2] + L):
                            if iz < 0 or iz >= nz:
                                continue
                            for kk in range(start[base + iz], start[base + iz + 1]):
                                ex = sx[kk] - qx
                                ey = sy[kk] - qy
                                ez = sz[kk] - qz
                                cnt = _insert(bd, bi, cnt, k, ex * ex + ey * ey + ez * ez, ids[kk], True)
            if cnt < k:
                continue
            # every unvisited point lies outside the box of cells c-L .. c+L; its
            # distance to the query is at least the gap to the nearest open face
            gap = np.inf
            for a in range(3):
                if c[a] - L > 0:
                    g = q[a] - (lo[a] + (c[a] - L) * s)
                    gap = min(gap, max(g, 0.0))
                if c[a] + L < dims[a] - 1:
                    g = (lo[a] + (c[a] + L + 1) * s) - q[a]
                    gap = min(gap, max(g, 0.0))
            if gap == np.inf:
                break
            gap *= 1.0 - 1e-5  # margin for rounding of the computed distances
            if bd[k - 1] < gap * gap:
                break
        for j in range(k):
            out_idx[qi, j] = bi[j]
            out_d2[qi, j] = bd[j]


@nb.njit(**_JIT_PAR)
def knn_cloud(points, n, queries, m, k, per_cell, max_cells, out_idx, out_d2):
    """k nearest of the first ``n`` points for the first ``m`` queries, ascending by
    (squared distance, index). points (N, 3), queries (M, 3), out_idx (M, k) and their
    squared distances out_d2 (M, k); requires k <= n. Rows >= m get index 0."""
    grid = _knn_grid(points, n, per_cell, max_cells)
    for blk in nb.prange((out_idx.shape[0] + QUERY_BLOCK - 1) // QUERY_BLOCK):
        _knn_block(blk, points, queries, m, k, grid, out_idx, out_d2)


@nb.njit(**_JIT_PAR)  # no prange: serial, but the parallel pipeline compiles it 3x faster
def knn_cloud_serial(points, n, queries, m, k, per_cell, max_cells, out_idx, out_d2):
    """``knn_cloud`` on the calling thread only (see ``_backend.use_parallel``)."""
    grid = _knn_grid(points, n, per_cell, max_cells)
    for blk in range((out_idx.shape[0] + QUERY_BLOCK - 1) // QUERY_BLOCK):
        _knn_block(blk, points, queries, m, k, grid, out_idx, out_d2)
