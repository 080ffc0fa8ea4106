"""Brute-force NumPy references, written independently of the library's own naive ops.

Every squared distance is ``dx*dx + dy*dy + dz*dz`` in the input precision, the
library's documented floating-point contract, so results can be compared exactly.
"""

from __future__ import annotations

import numpy as np
import torch


def sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = a - b
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def fps(xyz: np.ndarray, npoint: int, start: int | None = None) -> list[int]:
    """Textbook FPS of one cloud; start=None means the lexicographic start and
    lexicographic tie-break, otherwise index tie-break."""
    n = len(xyz)
    keys = [tuple(p) + (i,) for i, p in enumerate(xyz.tolist())]
    lex = start is None
    cur = min(range(n), key=lambda i: keys[i]) if lex else start
    out = [cur]
    mind = np.full(n, np.inf, dtype=xyz.dtype)
    for _ in range(1, npoint):
        mind = np.minimum(mind, sqdist(xyz, xyz[cur]))
        best = mind.max()
        ties = np.flatnonzero(mind == best)
        cur = int(min(ties, key=lambda i: keys[i])) if lex else int(ties[0])
        out.append(cur)
    return out


def ball_query(query, points, radii, nsample, qtime=None, ptime=None, qlen=None, plen=None, mode="nearest"):
    """Loops over batch and queries. query (B, M, 3) or (B, M, T, 3); radii list per |dt|.
    Returns idx (B, M, K), count (B, M), dists2 (B, M, K) as NumPy arrays."""
    query = query.detach().cpu().numpy()
    points = points.detach().cpu().numpy()
    B, M = query.shape[:2]
    N = points.shape[1]
    chained = query.ndim == 4
    qtime = np.zeros((B, M), int) if qtime is None else qtime.cpu().numpy()
    ptime = np.zeros((B, N), int) if ptime is None else ptime.cpu().numpy()
    r2 = np.asarray(radii, dtype=points.dtype)
    r2 = r2 * r2
    idx = np.zeros((B, M, nsample), np.int64)
    cnt = np.zeros((B, M), np.int64)
    d2o = np.zeros((B, M, nsample), points.dtype)
    for b in range(B):
        n = N if plen is None else int(plen[b])
        m = M if qlen is None else int(qlen[b])
        for i in range(M):
            pos = query[b, i][ptime[b]] if chained else np.broadcast_to(query[b, i], (N, 3))
            d2 = sqdist(points[b], pos)
            hits = []
            if i < m:
                for j in range(n):
                    dt = abs(int(ptime[b, j]) - int(qtime[b, i]))
                    if dt < len(r2) and d2[j] < r2[dt]:
                        hits.append(j)
            if mode == "nearest":
                hits.sort(key=lambda j: (d2[j], j))
            hits = hits[:nsample]
            cnt[b, i] = len(hits)
            pad = hits[0] if hits else 0
            row = hits + [pad] * (nsample - len(hits))
            idx[b, i] = row
            d2o[b, i] = d2[row]
    return idx, cnt, d2o


def knn(query, points, k, plen=None):
    query = query.detach().cpu().numpy()
    points = points.detach().cpu().numpy()
    B, M = query.shape[:2]
    idx = np.zeros((B, M, k), np.int64)
    d2o = np.zeros((B, M, k), points.dtype)
    for b in range(B):
        n = points.shape[1] if plen is None else int(plen[b])
        for i in range(M):
            d2 = sqdist(points[b, :n], query[b, i])
            order = sorted(range(n), key=lambda j: (d2[j], j))[:k]
            idx[b, i] = order
            d2o[b, i] = d2[order]
    return idx, d2o


def random_cloud(gen: torch.Generator, B: int, N: int, kind: str = "uniform", dtype=torch.float32) -> torch.Tensor:
    """uniform cube, lidar-like slab, integer lattice (many exact ties and duplicates),
    or clustered (dense blobs and empty space)."""
    if kind == "uniform":
        x = torch.rand(B, N, 3, generator=gen, dtype=torch.float64)
    elif kind == "slab":
        x = torch.rand(B, N, 3, generator=gen, dtype=torch.float64) * torch.tensor([4.0, 4.0, 0.3], dtype=torch.float64)
    elif kind == "lattice":
        x = torch.randint(0, 4, (B, N, 3), generator=gen).double() * 0.25
    elif kind == "clustered":
        centres = torch.rand(B, 4, 3, generator=gen, dtype=torch.float64) * 3
        which = torch.randint(0, 4, (B, N), generator=gen)
        x = torch.gather(centres, 1, which.unsqueeze(-1).expand(-1, -1, 3))
        x = x + 0.05 * torch.randn(B, N, 3, generator=gen, dtype=torch.float64)
    else:
        raise ValueError(kind)
    return x.to(dtype)
