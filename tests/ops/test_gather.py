import pytest
import torch

from meteornet.ops import gather


def test_values_and_shapes(gen):
    v = torch.randn(3, 7, 4, generator=gen)
    idx = torch.randint(0, 7, (3, 5, 2), generator=gen)
    out = gather(v, idx)
    assert out.shape == (3, 5, 2, 4)
    for b in range(3):
        assert torch.equal(out[b], v[b][idx[b]])
    v2 = torch.randn(3, 7, generator=gen)
    assert torch.equal(gather(v2, idx)[1], v2[1][idx[1]])


def test_gradient_accumulates_repeats(gen):
    v = torch.randn(2, 4, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    idx = torch.tensor([[0, 0, 3], [1, 2, 2]])
    gather(v, idx).sum().backward()
    want = torch.zeros(2, 4, 3, dtype=torch.float64)
    want[0, 0] = 2
    want[0, 3] = 1
    want[1, 1] = 1
    want[1, 2] = 2
    assert torch.equal(v.grad, want)
    assert torch.autograd.gradcheck(lambda x: gather(x, idx), (v,))


def test_bad_inputs():
    v = torch.randn(2, 4, 3)
    with pytest.raises(ValueError, match="idx must have shape"):
        gather(v, torch.zeros(3, 2, dtype=torch.long))
    with pytest.raises(TypeError, match="idx must have an integer dtype"):
        gather(v, torch.zeros(2, 2))
    with pytest.raises(ValueError, match="values must have shape"):
        gather(torch.randn(2, 4, 3, 1), torch.zeros(2, 2, dtype=torch.long))
