"""Farthest point sampling."""

from __future__ import annotations

import numbers

import torch
from torch import Tensor

from . import _backend
from ._register import op
from ._validate import check_finite, check_float, check_int_values, check_lengths, check_positive_int

START_MODES = ("lexmin", "first", "random")


def _lex_rank(xyz: Tensor) -> Tensor:
    """(B, N) rank of every point in lexicographic (x, y, z) order, ties by index."""
    B, N, _ = xyz.shape
    order = torch.arange(N, device=xyz.device).expand(B, N)
    for axis in (2, 1, 0):  # least significant key first; stable sorts keep index order
        key = torch.gather(xyz[..., axis], 1, order)
        order = torch.gather(order, 1, torch.sort(key, dim=1, stable=True).indices)
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(N, device=xyz.device).expand(B, N).contiguous())
    return rank


def _lex_starts(rank: Tensor, lens: Tensor) -> Tensor:
    """(B,) the valid point of smallest lexicographic ``rank`` (B, N) of every cloud."""
    N = rank.shape[1]
    valid = torch.arange(N, device=rank.device).unsqueeze(0) < lens.unsqueeze(1)
    return torch.argmin(torch.where(valid, rank, torch.full_like(rank, N)), dim=1)


#: ``start`` codes of the registered op: an index >= 0, or one of these
_LEXMIN, _RANDOM = -1, -2


def _fps_static(xyz, npoint, lengths, start, generator):
    """The checks that need no tensor values (they run while tracing too); ``start`` as
    the op's code, with the uniform draw of ``"random"`` (float64 ``(B,)``)."""
    check_float("xyz", xyz, shape=(None, None, 3), finite=False)
    npoint = check_positive_int("npoint", npoint)
    B, N, _ = xyz.shape
    lengths = check_lengths("lengths", lengths, B, N, xyz.device, values=False)
    u = None
    if isinstance(start, numbers.Integral) and not isinstance(start, bool):
        if start < 0:
            raise ValueError(f"start={start} is not a valid point index for every cloud")
        code = int(start)
    elif start == "first":
        code = 0
    elif start == "lexmin":
        code = _LEXMIN
    elif start == "random":
        code = _RANDOM
        u = torch.rand(B, generator=generator, dtype=torch.float64, device="cpu").to(xyz.device)
    else:
        raise ValueError(f"start must be one of {', '.join(map(repr, START_MODES))} or an int, got {start!r}")
    return npoint, lengths, code, u


def _fps_values(xyz, npoint, lengths, code, u, allow_repeat):
    """The checks of values (run by the op): lengths, NaN, the start within every cloud;
    returns ``(lens, counts, starts, lex)`` (``starts`` None: lexicographic start)."""
    B, N, _ = xyz.shape
    check_finite("xyz", xyz)
    if lengths is not None:
        check_int_values("lengths", lengths, 0, N)
    lens = lengths if lengths is not None else torch.full((B,), N, dtype=torch.long, device=xyz.device)
    if B and int(lens.min()) == 0:
        b = int(torch.nonzero(lens == 0)[0])
        raise ValueError(f"xyz: cloud {b} has no points (lengths[{b}] == 0)")
    if not allow_repeat and B and npoint > int(lens.min()):
        b = int(torch.argmin(lens))
        raise ValueError(
            f"npoint={npoint} exceeds the {int(lens[b])} points of cloud {b}; "
            "pass allow_repeat=True to repeat the sampled sequence"
        )
    counts = torch.clamp(lens, max=npoint)
    lex, starts = code == _LEXMIN, None
    if code >= 0:
        if B and code >= int(lens.min()):
            raise ValueError(f"start={code} is not a valid point index for every cloud")
        starts = torch.full((B,), code, dtype=torch.long, device=xyz.device)
    elif code == _RANDOM:
        starts = torch.minimum((u * lens).long(), lens - 1)
    return lens, counts, starts, lex


def _prepare(xyz, npoint, lengths, start, generator, allow_repeat):
    npoint, lengths, code, u = _fps_static(xyz, npoint, lengths, start, generator)
    return (npoint, *_fps_values(xyz, npoint, lengths, code, u, allow_repeat))


def _repeat_fill(out: Tensor, counts: Tensor, npoint: int) -> Tensor:
    """Clouds that had fewer than npoint points: cycle their sampled sequence."""
    if bool((counts < npoint).any()):
        j = torch.arange(npoint, device=out.device)
        src = j.unsqueeze(0) % counts.unsqueeze(1)
        out = torch.gather(out, 1, src)
    return out


def farthest_point_sample(
    xyz: Tensor,
    npoint: int,
    *,
    lengths: Tensor | None = None,
    start: str | int = "lexmin",
    generator: torch.Generator | None = None,
    allow_repeat: bool = False,
    backend: str = "auto",
) -> Tensor:
    """Exact farthest point sampling.

    Starting from one point, repeatedly pick the point whose distance to the already
    picked set is largest (squared Euclidean distances, computed in the input precision).

    Args:
        xyz: ``(B, N, 3)`` float coordinates.
        npoint: number of samples ``S``.
        lengths: optional ``(B,)`` number of valid points per cloud (the rest is padding
            and never picked).
        start: ``"lexmin"`` (default) starts at the lexicographically smallest point
            (x, then y, then z) and breaks distance ties the same way, so the sampled
            *points* do not depend on the order of the input; ``"first"`` starts at index
            0 and breaks ties by index, as the original PointNet++/MeteorNet kernel;
            ``"random"`` starts at a uniformly random valid point (``generator``); an
            ``int`` starts at that index.
        allow_repeat: if a cloud has fewer than ``npoint`` valid points, raise (default)
            or, when True, cycle its full sampled sequence to fill ``npoint`` slots.
        backend: ``"auto"``, ``"numba"`` (CPU) or ``"torch"``.

    Returns:
        ``(B, S)`` int64 indices into dim 1 of ``xyz``.
    """
    npoint, lengths, code, u = _fps_static(xyz, npoint, lengths, start, generator)
    _backend.check_backend(backend, xyz.device)
    return torch.ops.meteornet.farthest_point_sample(xyz.detach(), npoint, lengths, code, u, allow_repeat, backend)


@op("meteornet::farthest_point_sample")
def _fps_op(xyz: Tensor, npoint: int, lengths: Tensor | None, start: int, random_u: Tensor | None,
            allow_repeat: bool, backend: str) -> Tensor:
    """The registered op behind :func:`farthest_point_sample` (``start``: an index, -1
    lexicographic, -2 random from ``random_u``): checks the values, then runs the kernel of
    the device (Numba on CPU; Triton, else chunked PyTorch, on CUDA)."""
    lens, counts, starts, lex = _fps_values(xyz, npoint, lengths, start, random_u, allow_repeat)
    which = _backend.resolve(backend, xyz.device)
    if xyz.shape[0] == 0:  # no cloud: no sample
        return torch.zeros((0, npoint), dtype=torch.long, device=xyz.device)
    if which == "triton" and xyz.dtype != torch.float64:
        return _fps_triton(xyz, npoint, lens, counts, starts, lex)
    if which in ("torch", "triton"):
        return _fps_torch(xyz, npoint, lens, counts, starts, lex)
    from . import _numba_kernels as K

    B = xyz.shape[0]
    pts = _backend.to_numpy(xyz, _backend.kernel_dtype(xyz.dtype))
    out = torch.zeros((B, npoint), dtype=torch.long)
    starts_np = (starts if starts is not None else torch.full((B,), -1, dtype=torch.long)).cpu().numpy()
    work = B * xyz.shape[1] * npoint
    with _backend.choose_kernel(K.fps_batch, K.fps_batch_serial, work if B > 1 else 0, "fps") as kernel:
        if B == 1:  # one cloud is sampled serially: no thread pool to launch
            K.fps_one(pts[0], int(lens[0]), int(counts[0]), int(starts_np[0]), lex, out.numpy()[0])
        else:
            kernel(pts, lens.cpu().numpy(), counts.cpu().numpy(), starts_np, lex, out.numpy())
    return _repeat_fill(out, counts, npoint)


@_fps_op.register_fake
def _(xyz, npoint, lengths, start, random_u, allow_repeat, backend):
    return xyz.new_empty((xyz.shape[0], npoint), dtype=torch.long)


def _fps_triton(xyz, npoint, lens, counts, starts, lex):
    from . import _triton_kernels as TK

    x = xyz.detach().float().contiguous()
    if not lex:
        return _repeat_fill(TK.fps(x, lens.contiguous(), starts.long().contiguous(), npoint), counts, npoint)
    # the lexicographic tie rule = the kernel's smaller-index rule on the valid points sorted
    # lexicographically (then the padding): the same distances, in an order where index is rank,
    # and the lexicographic start (the valid point of smallest rank) is position 0
    B, N, _ = x.shape
    ar = torch.arange(N, device=x.device).expand(B, N)
    order = torch.argsort(torch.where(ar < lens.view(B, 1), _lex_rank(x), N + ar), dim=1)
    xs = x.gather(1, order.unsqueeze(-1).expand(B, N, 3)).contiguous()
    out = TK.fps(xs, lens.contiguous(), torch.zeros(B, dtype=torch.long, device=x.device), npoint)
    return _repeat_fill(order.gather(1, out), counts, npoint)


def _fps_torch(xyz, npoint, lens, counts, starts, lex):
    B, N, _ = xyz.shape
    dev = xyz.device
    x = xyz.detach()
    if x.dtype not in (torch.float32, torch.float64):
        x = x.float()
    px, py, pz = x[..., 0], x[..., 1], x[..., 2]
    ar = torch.arange(N, device=dev)
    valid = ar.unsqueeze(0) < lens.unsqueeze(1)
    rank = _lex_rank(x) if lex else ar.expand(B, N)
    big = torch.full_like(rank, N)
    if starts is None:
        starts = _lex_starts(rank, lens)
    mind = torch.full((B, N), float("inf"), dtype=x.dtype, device=dev)
    mind = torch.where(valid, mind, torch.full_like(mind, -float("inf")))
    out = torch.zeros((B, npoint), dtype=torch.long, device=dev)
    cur = starts
    out[:, 0] = cur
    for i in range(1, npoint):
        c = x.gather(1, cur.view(B, 1, 1).expand(B, 1, 3))  # (B, 1, 3)
        dx = px - c[..., 0]
        dy = py - c[..., 1]
        dz = pz - c[..., 2]
        mind = torch.minimum(mind, dx * dx + dy * dy + dz * dz)
        if lex:
            best = mind.max(dim=1, keepdim=True).values
            cur = torch.argmin(torch.where(mind == best, rank, big), dim=1)
        else:
            cur = torch.argmax(mind, dim=1)
        out[:, i] = cur
    return _repeat_fill(out, counts, npoint)


def farthest_point_sample_naive(
    xyz: Tensor,
    npoint: int,
    *,
    lengths: Tensor | None = None,
    start: str | int = "lexmin",
    generator: torch.Generator | None = None,
    allow_repeat: bool = False,
    backend: str = "auto",
) -> Tensor:
    """Reference: the textbook loop, one cloud and one sample at a time (same signature
    and semantics as :func:`farthest_point_sample`; ``backend`` is ignored)."""
    npoint, lens, counts, starts, lex = _prepare(xyz, npoint, lengths, start, generator, allow_repeat)
    B = xyz.shape[0]
    out = torch.zeros((B, npoint), dtype=torch.long)
    for b in range(B):
        n = int(lens[b])
        p = xyz[b, :n].detach().cpu()
        if p.dtype not in (torch.float32, torch.float64):
            p = p.float()
        keys = [(tuple(p[i].tolist()), i) for i in range(n)] if lex else None
        cur = int(starts[b]) if starts is not None else min(range(n), key=lambda i: keys[i])
        mind = torch.full((n,), float("inf"), dtype=p.dtype)
        out[b, 0] = cur
        for i in range(1, int(counts[b])):
            d = p - p[cur]
            mind = torch.minimum(mind, d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
            best = mind.max()
            ties = torch.nonzero(mind == best).flatten().tolist()
            cur = min(ties, key=lambda i: keys[i]) if lex else ties[0]
            out[b, i] = cur
    return _repeat_fill(out, counts, npoint).to(xyz.device)
