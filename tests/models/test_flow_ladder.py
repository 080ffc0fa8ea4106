"""The scene-flow learning ladder, rungs (a) and (b), at test size: FlowNet3D (a small width)
learns the motion of a translated scene from scratch in under a minute, through the same
engine as ``meteornet train``, and beats zero flow by a margin on unseen scenes, with the
same points in both frames (a) and with every frame sampled anew (b).

The longer ladder (every rung on the quick preset's scenes) is ``meteornet reproduce
flow-ladder``."""

import pytest

from meteornet.reproduce.flow_ladder import rung_config, zero_flow_metrics

TINY = [
    "model.name=flownet3d", "num_frames=2", "model.npoints=[64,16,8,4]", "model.sa_radius=[0.82,1.3,1.8,2.7]",
    "model.width=0.125", "data.params.num_points=128", "data.params.extent=4.0", "data.params.num_objects=[4,6]",
    "data.params.ground_share=0.0", "data.params.terrain=0.0", "data.params.ego_speed=1.0", "data.train_size=1600",
    "data.val_size=16", "data.test_size=64", "train.epochs=4", "train.lr=4e-3", "train.batch_size=16",
    "log.progress=never", "log.tensorboard=false", "train.threads=1",
]

#: rung (b): without exact correspondences the sampling jitter of a 128-point frame hides a
#: 1 m motion, so the motion is larger (2.5 m a frame; measured: 0.526 x zero flow's EPE, 87 s
#: beside another run; 256-point frames, 1.5 m and 6 epochs at batch 8 gave 0.514 in 165 s alone)
TINY_B = [*TINY, "data.params.ego_speed=2.5"]


@pytest.mark.slow
@pytest.mark.parametrize("rung,extra", [("a", TINY), ("b", TINY_B)])
def test_ladder_rung_learns(tmp_path, rung, extra):
    from meteornet.engine.trainer import fit

    cfg = rung_config(rung, "flow-synthetic-quick", tmp_path / rung, extra)
    res = fit(cfg)
    zero = zero_flow_metrics(cfg)["epe"]
    assert res["metrics"]["epe"] <= 0.6 * zero, (res["metrics"]["epe"], zero)


@pytest.mark.slow
def test_ladder_command_writes_its_table_and_fails_on_a_rung_below_the_margin(tmp_path, capsys):
    """A 2-step run cannot pass: the command says so by its exit code and in the table."""
    from meteornet.cli import main

    out = tmp_path / "ladder"
    args = ["reproduce", "flow-ladder", "--rungs", "a", "--out", str(out), *TINY, "data.train_size=16", "train.epochs=1"]
    assert main(args) == 1
    table = (out / "ladder.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| a |"))
    assert "scene translated, same points" in row and row.rstrip().endswith("| NO |")
    assert main(args) == 1  # a finished rung is read back, not trained again
    assert "epoch 1/1" not in capsys.readouterr().out.split("== rung a")[-1]
    with pytest.raises(SystemExit):
        main(["reproduce", "flow-ladder", "--rungs", "z", "--out", str(out)])
