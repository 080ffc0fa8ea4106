"""load_run: one read of a checkpoint gives the run's network (weights, eval mode), task and
configuration, as eval / predict use it."""

import pytest
import torch

from meteornet.config import resolve_config
from meteornet.engine import fit, load_run


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = resolve_config(preset="seg-synthetic-quick", overrides=[
        "data.train_size=4", "data.val_size=2", "data.test_size=2", "data.params.num_points=64",
        "model.npoints=[32,16,8,4]", "train.batch_size=2", "train.max_steps=2", "log.progress=never",
        "log.tensorboard=false", f"out_dir={out}"])
    fit(cfg)
    return out / "best.pt", cfg


def test_load_run_reads_once_and_gives_the_trained_network(ckpt, monkeypatch):
    path, cfg = ckpt
    calls = []
    real = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    run = load_run(path)
    assert len(calls) == 1
    assert not run.model.training and run.device == torch.device("cpu")
    stored = real(path, weights_only=True)["model"]
    assert all(torch.equal(v, stored[k]) for k, v in run.model.state_dict().items())
    assert run.config["model"]["name"] == cfg["model"]["name"] and run.config["num_frames"] == cfg["num_frames"]
    assert len(run.dataset("test")) == 2
    x = torch.rand(1, cfg["num_frames"], 64, 3) * 10
    with torch.no_grad():
        assert run.model(x).shape[:3] == (1, cfg["num_frames"], 64)


def test_data_root_is_refused_for_generated_data(ckpt, tmp_path):
    with pytest.raises(ValueError, match="data_root does not apply: .*generated data"):
        load_run(ckpt[0], data_root=tmp_path)
