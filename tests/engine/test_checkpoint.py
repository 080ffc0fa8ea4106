import random

import numpy as np
import pytest
import torch

from meteornet.engine import checkpoint as ck
from meteornet.engine import load_checkpoint, save_checkpoint
from meteornet.models import create_model


def small():
    return create_model("meteornet_toy")


def test_roundtrip_plain_and_weights_only(tmp_path):
    torch.manual_seed(0)
    model = small()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.StepLR(opt, 10, 0.7)
    model(torch.rand(4, 4, 1, 3) * 100).sum().backward()
    opt.step()
    sched.step()
    path = save_checkpoint(tmp_path / "run" / "last.pt", model=model, config={"model": model.config, "lr": 1e-3},
                           epoch=3, step=120, optimizer=opt, scheduler=sched, extra={"best": np.float32(0.5)})
    raw = torch.load(path, weights_only=True)  # plain data only
    assert raw["epoch"] == 3 and raw["step"] == 120 and raw["config"]["model"]["name"] == "meteornet_toy"
    other = small()
    state = load_checkpoint(path, model=other, config={"model": model.config})
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), other.state_dict().values()))
    opt2 = torch.optim.Adam(other.parameters(), lr=1e-3)
    opt2.load_state_dict(state["optimizer"])
    assert opt2.state_dict()["state"][0]["step"] == opt.state_dict()["state"][0]["step"]
    assert state["extra"]["best"] == 0.5


def test_rng_state_restores_every_generator(tmp_path):
    torch.manual_seed(1)
    np.random.seed(1)
    random.seed(1)
    save_checkpoint(tmp_path / "c.pt", model=small(), config={}, epoch=0, step=0)
    want = (torch.rand(3), np.random.rand(3), random.random())
    ck.set_rng_state(load_checkpoint(tmp_path / "c.pt")["rng"])
    got = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(want[0], got[0]) and np.array_equal(want[1], got[1]) and want[2] == got[2]


def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    save_checkpoint(path, model=small(), config={"v": 1}, epoch=1, step=1)
    before = path.read_bytes()

    def broken(obj, f):
        f.write(b"half a checkpoint")
        raise KeyboardInterrupt  # killed mid-write

    monkeypatch.setattr(ck.torch, "save", broken)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, model=small(), config={"v": 2}, epoch=2, step=2)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]  # no temporary left behind


def test_refusals_name_the_file_and_the_difference(tmp_path):
    path = tmp_path / "c.pt"
    model = create_model("faf_toy", grid=1.0)
    save_checkpoint(path, model=model, config={"model": model.config}, epoch=0, step=0)
    with pytest.raises(FileNotFoundError, match="missing.pt does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=r"bad.pt is not a PyTorch checkpoint \(its 100 bytes are not a zip archive"):
        load_checkpoint(bad)
    other = create_model("faf_toy", grid=0.5)
    with pytest.raises(ValueError, match=r"another configuration:\n  model.grid: 1.0 in the checkpoint, 0.5 here"):
        load_checkpoint(path, model=other, config={"model": other.config})
    with pytest.raises(ValueError, match="does not fit this model"):
        load_checkpoint(path, model=other)
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="foreign.pt is a PyTorch file but not a meteornet checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
