import numpy as np
import pytest
import torch

from meteornet.ops import farthest_point_sample, farthest_point_sample_naive
from tests.conftest import DEVICE_BACKENDS
from tests.ops.reference import fps as fps_ref
from tests.ops.reference import random_cloud

KINDS = ["uniform", "slab", "lattice", "clustered"]


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("B,N,S", [(1, 1, 1), (1, 7, 7), (2, 100, 17), (3, 700, 64), (1, 3000, 300)])
def test_matches_bruteforce(device, backend, kind, B, N, S, gen):
    xyz = random_cloud(gen, B, N, kind)
    for start in ("lexmin", "first", 3 % N):
        got = farthest_point_sample(xyz.to(device), S, start=start, backend=backend).cpu()
        s = None if start == "lexmin" else (0 if start == "first" else start)
        want = torch.tensor([fps_ref(xyz[b].numpy(), S, s) for b in range(B)])
        assert torch.equal(got, want), (kind, start)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_naive_and_backends_agree_float_types(dtype, gen):
    xyz = random_cloud(gen, 4, 2000, "slab", dtype)
    ref = farthest_point_sample_naive(xyz, 200)
    assert torch.equal(farthest_point_sample(xyz, 200, backend="numba"), ref)
    assert torch.equal(farthest_point_sample(xyz, 200, backend="torch"), ref)


def test_large_cloud_bruteforce(gen):
    # the blocked kernel at the size MeteorNet-seg meets, against the textbook loop
    xyz = random_cloud(gen, 1, 16384, "slab")
    got = farthest_point_sample(xyz, 2048, start="first")
    assert got[0].tolist() == fps_ref(xyz[0].numpy(), 2048, 0)


@pytest.mark.parametrize("kind", KINDS)
def test_lexmin_is_order_independent(kind, gen):
    """The sampled points do not depend on the order of the input (paper property 1)."""
    xyz = random_cloud(gen, 2, 500, kind)
    perm = torch.randperm(500, generator=gen)
    a = farthest_point_sample(xyz, 60)
    b = farthest_point_sample(xyz[:, perm], 60)
    pa = torch.gather(xyz, 1, a.unsqueeze(-1).expand(-1, -1, 3))
    pb = torch.gather(xyz[:, perm], 1, b.unsqueeze(-1).expand(-1, -1, 3))
    assert torch.equal(pa, pb)


def test_first_start_is_index_zero_and_unique(gen):
    xyz = random_cloud(gen, 2, 300, "uniform")
    idx = farthest_point_sample(xyz, 300, start="first")
    assert (idx[:, 0] == 0).all()
    for row in idx:
        assert sorted(row.tolist()) == list(range(300))  # a permutation when S == N


@pytest.mark.parametrize("device,backend", DEVICE_BACKENDS)
def test_lengths(device, backend, gen):
    xyz = random_cloud(gen, 3, 400, "uniform")
    lengths = torch.tensor([400, 37, 150])
    got = farthest_point_sample(xyz.to(device), 30, lengths=lengths, backend=backend).cpu()
    for b in range(3):
        n = int(lengths[b])
        assert got[b].tolist() == fps_ref(xyz[b, :n].numpy(), 30, None)
        assert int(got[b].max()) < n


def test_allow_repeat_cycles_the_sequence(gen):
    xyz = random_cloud(gen, 2, 50, "uniform")
    lengths = torch.tensor([50, 4])
    with pytest.raises(ValueError, match="npoint=10 exceeds the 4 points of cloud 1"):
        farthest_point_sample(xyz, 10, lengths=lengths)
    for backend in ("numba", "torch"):
        got = farthest_point_sample(xyz, 10, lengths=lengths, allow_repeat=True, backend=backend)
        full = fps_ref(xyz[1, :4].numpy(), 4, None)
        assert got[1].tolist() == (full * 3)[:10]
        assert got[0].tolist() == fps_ref(xyz[0].numpy(), 10, None)


def test_random_start_is_seeded_and_valid(gen):
    xyz = random_cloud(gen, 4, 100, "uniform")
    lengths = torch.tensor([100, 10, 1, 55])
    a = farthest_point_sample(xyz, 1, lengths=lengths, start="random", generator=torch.Generator().manual_seed(7))
    b = farthest_point_sample(xyz, 1, lengths=lengths, start="random", generator=torch.Generator().manual_seed(7))
    assert torch.equal(a, b)
    assert (a[:, 0] < lengths).all()
    starts = [
        int(farthest_point_sample(xyz[:1], 1, start="random", generator=torch.Generator().manual_seed(s))[0, 0])
        for s in range(20)
    ]
    assert len(set(starts)) > 5


def test_duplicates_never_picked_twice_before_exhaustion():
    xyz = torch.tensor([[[0.0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0]]])
    idx = farthest_point_sample(xyz, 3)
    picked = xyz[0, idx[0]]
    assert len({tuple(p) for p in picked.tolist()}) == 3


def test_half_precision_is_sampled_in_float32(gen):
    xyz = random_cloud(gen, 1, 300, "uniform")
    got = farthest_point_sample(xyz.to(torch.bfloat16), 20)
    assert got[0].tolist() == fps_ref(xyz.to(torch.bfloat16).float()[0].numpy(), 20, None)


@pytest.mark.parametrize(
    "args,kwargs,exc,msg",
    [
        ((torch.rand(2, 10),), {}, ValueError, r"xyz must have shape \(\?, \?, 3\)"),
        ((torch.rand(2, 10, 2),), {}, ValueError, "xyz must have size 3 in dim 2"),
        ((torch.randint(0, 5, (2, 10, 3)),), {}, TypeError, "xyz must have a floating dtype"),
        ((torch.tensor([[[0.0, float("nan"), 0]]]),), {}, ValueError, "xyz contains NaN or inf"),
        ((torch.tensor([[[0.0, float("inf"), 0]]]),), {}, ValueError, "xyz contains NaN or inf"),
        (([[0.0, 0.0, 0.0]],), {}, TypeError, "xyz must be a torch.Tensor"),
    ],
)
def test_bad_xyz(args, kwargs, exc, msg):
    with pytest.raises(exc, match=msg):
        farthest_point_sample(*args, 1, **kwargs)


def test_bad_arguments():
    xyz = torch.rand(2, 10, 3)
    with pytest.raises(ValueError, match="npoint must be >= 1"):
        farthest_point_sample(xyz, 0)
    with pytest.raises(TypeError, match="npoint must be an int"):
        farthest_point_sample(xyz, 2.5)
    with pytest.raises(ValueError, match="npoint=11 exceeds the 10 points of cloud 0"):
        farthest_point_sample(xyz, 11)
    with pytest.raises(ValueError, match="start must be one of"):
        farthest_point_sample(xyz, 2, start="middle")
    with pytest.raises(ValueError, match="start=10 is not a valid point index"):
        farthest_point_sample(xyz, 2, start=10)
    with pytest.raises(ValueError, match=r"lengths must have shape \(2,\)"):
        farthest_point_sample(xyz, 2, lengths=torch.tensor([3]))
    with pytest.raises(ValueError, match="lengths must be <= 10"):
        farthest_point_sample(xyz, 2, lengths=torch.tensor([3, 11]))
    with pytest.raises(ValueError, match=r"cloud 1 has no points \(lengths\[1\] == 0\)"):
        farthest_point_sample(xyz, 1, lengths=torch.tensor([3, 0]))
    with pytest.raises(TypeError, match="lengths must have an integer dtype"):
        farthest_point_sample(xyz, 1, lengths=torch.tensor([3.0, 2.0]))
    with pytest.raises(ValueError, match="backend must be one of"):
        farthest_point_sample(xyz, 1, backend="cuda")


def test_numba_backend_refuses_other_devices():
    xyz = torch.rand(1, 10, 3, device="meta")
    from meteornet.ops import _backend

    with pytest.raises(ValueError, match="backend='numba' runs on CPU tensors only"):
        _backend.resolve("numba", xyz.device)


def test_matches_independent_numpy_float32_fps(gen):
    """The research note's check: identical sequence to a float32 NumPy FPS from index 0."""
    xyz = random_cloud(gen, 1, 4096, "slab")
    pts = xyz[0].numpy()
    mind = np.full(len(pts), np.inf, np.float32)
    cur, seq = 0, [0]
    for _ in range(511):
        d = pts - pts[cur]
        mind = np.minimum(mind, d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        cur = int(np.argmax(mind))
        seq.append(cur)
    assert farthest_point_sample(xyz, 512, start="first")[0].tolist() == seq
