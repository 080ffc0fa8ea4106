import numpy as np
import pytest
import torch

from meteornet.data.generated.toy import (
    CUBE,
    DIRECTIONS,
    STEP_RANGES,
    make_toy_particles,
    toy_splits,
)


def test_paper_recipe_statistics():
    train, val = toy_splits(0)
    assert train.points.shape == (2000, 4, 1, 3) and val.points.shape == (200, 4, 1, 3)
    assert train.labels.bincount().tolist() == [500] * 4 and val.labels.bincount().tolist() == [50] * 4
    for d in (train, val):
        p = d.points[:, :, 0].double()
        assert (p >= 0).all() and (p <= CUBE).all()  # the particle never leaves the cube
        steps = (p[:, 1:] - p[:, :-1]).norm(dim=-1)  # (S, 3)
        for c, (lo, hi) in enumerate(STEP_RANGES):
            s = steps[d.labels == c]
            assert (s >= lo - 1e-4).all() and (s <= hi + 1e-4).all(), c
            assert torch.allclose(s, d.steps[d.labels == c], atol=1e-4)
        # motion along the drawn axis direction only
        moving = d.labels > 0
        unit = (p[moving, -1] - p[moving, 0]) / steps[moving].sum(1, keepdim=True)
        assert torch.allclose(unit, torch.from_numpy(DIRECTIONS)[d.directions[moving]], atol=1e-3)
    assert set(train.directions.tolist()) == set(range(6))
    counts = np.bincount(train.directions.numpy(), minlength=6)
    assert counts.min() > 250  # about uniform (333 expected)


def test_seeded_and_independent():
    a, b = make_toy_particles(40, 3), make_toy_particles(40, 3)
    assert torch.equal(a.points, b.points) and torch.equal(a.labels, b.labels)
    assert not torch.equal(make_toy_particles(40, 4).points, a.points)
    train, val = toy_splits(0)
    assert not torch.equal(train.points[:200], val.points)


def test_bad_size():
    with pytest.raises(ValueError, match="multiple of 4"):
        make_toy_particles(10, 0)
