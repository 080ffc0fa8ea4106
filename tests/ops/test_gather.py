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


def test_indices_outside_the_cloud_are_refused():
    """An index N or -1 would read another cloud's row (or wrap): refused by name."""
    values = torch.arange(8.0).reshape(2, 4, 1)
    with pytest.raises(ValueError, match=r"idx holds 4, outside \[0, 4\)"):
        gather(values, torch.tensor([[4], [0]]))
    with pytest.raises(ValueError, match=r"idx holds -1, outside \[0, 4\)"):
        gather(values, torch.tensor([[0], [-1]]))
    # with lengths: each cloud's own valid rows
    with pytest.raises(ValueError, match=r"idx of cloud 1 holds 2, outside its lengths\[1\] = 2 rows"):
        gather(values, torch.tensor([[3], [2]]), lengths=torch.tensor([4, 2]))
    assert gather(values, torch.tensor([[3], [1]]), lengths=torch.tensor([4, 2])).flatten().tolist() == [3.0, 5.0]
    assert gather(values, torch.zeros(2, 0, dtype=torch.long)).shape == (2, 0, 1)
