import numpy as np
import pytest
import torch

from meteornet.data.generated.synthetic_action import (
    ACTIONS,
    REVERSED_PAIRS,
    UNITS,
    ActionConfig,
    SyntheticAction,
    _skeleton,
    make_action_sequence,
)


@pytest.mark.parametrize("pair", REVERSED_PAIRS)
def test_reversed_pairs_hold_the_same_poses_in_opposite_order(pair):
    p = np.linspace(0.1, 0.9, 9)
    a = _skeleton(pair[0], p, 1.0)
    b = _skeleton(pair[1], 1 - p, 1.0)
    assert np.allclose(a, b)  # pose of "lower" at 1-p == pose of "raise" at p
    assert not np.allclose(a[0], a[-1])  # and the action does move


def test_every_action_moves_and_differs():
    p = np.linspace(0, 1, 12)
    poses = [_skeleton(k, p, 1.0) for k in range(len(ACTIONS))]
    for k, s in enumerate(poses):
        assert np.abs(s - s[:1]).max() > 0.05, ACTIONS[k]
        assert (s[..., 2] > -0.05).all(), ACTIONS[k]  # nothing goes through the floor
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            assert not np.allclose(poses[i], poses[j]), (ACTIONS[i], ACTIONS[j])


def test_sequences_are_sampled_per_frame_and_seeded():
    cfg = ActionConfig(num_frames=6, num_points=300)
    a = make_action_sequence(5, 0, cfg)
    assert a.shape == (6, 300, 3) and a.dtype == torch.float32
    assert torch.equal(a, make_action_sequence(5, 0, cfg))
    assert not (a[0].unsqueeze(1) == a[1].unsqueeze(0)).all(-1).any()  # no point recurs
    height = (a[..., 2].max() - a[..., 2].min()) / UNITS
    assert 1.2 < height < 2.2  # a figure of about human size, in MSR loader units
    with pytest.raises(ValueError, match=r"action must be in \[0, 14\)"):
        make_action_sequence(0, 14)


def test_dataset_is_balanced():
    ds = SyntheticAction("train", 28, seed=3, config=ActionConfig(num_frames=4, num_points=64))
    assert ds.labels.bincount(minlength=14).tolist() == [2] * 14
    x = ds[5]
    assert x["points"].shape == (4, 64, 3) and int(x["label"]) == int(ds.labels[5])
    assert torch.equal(ds[5]["points"], x["points"])
    with pytest.raises(ValueError, match="multiple of 14"):
        SyntheticAction("train", 20)
