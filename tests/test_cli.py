import json

import numpy as np
import pytest
import torch
import yaml

from meteornet.cli import main

from .engine.helpers import TINY


def _train(tmp_path, task, *more):
    preset, over = TINY[task]
    sizes = ["data.train_size=14", "data.val_size=14", "data.test_size=14"] if task == "cls" else \
        ["data.train_size=8", "data.val_size=4", "data.test_size=4"]
    out = tmp_path / task
    rc = main(["train", "--preset", preset, "--out", str(out), *over, *sizes, "train.epochs=1", "train.batch_size=4",
               "log.progress=never", "log.tensorboard=false", *more])
    assert rc == 0
    return out


def test_presets_are_listed(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    assert "flow-synthetic-quick" in out and "task=seg" in out


@pytest.mark.slow
@pytest.mark.isa
def test_train_eval_predict_flow(tmp_path, capsys):
    out = _train(tmp_path, "flow")
    printed = capsys.readouterr().out
    assert "# resolved configuration" in printed and "name: meteornet_flow" in printed
    assert main(["eval", "--checkpoint", str(out / "best.pt"), "--split", "val", "--output", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["split"] == "val" and np.isfinite(m["metrics"]["epe"]) and m["bf16"] is False
    assert main(["eval", "--checkpoint", str(out / "best.pt"), "--split", "val", "--bf16", "--output", str(tmp_path / "b.json")]) == 0
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["bf16"] is True and abs(b["metrics"]["epe"] - m["metrics"]["epe"]) < 0.05 * m["metrics"]["epe"] + 1e-3
    assert "bfloat16 autocast" in capsys.readouterr().out
    assert main(["eval", "--checkpoint", str(out / "best.pt"), "--backward-flow", "icp"]) == 1  # direct grouping
    assert "applies to scene-flow networks with chained-flow grouping" in capsys.readouterr().err
    rng = np.random.default_rng(0)
    files = []
    for t, n in enumerate((80, 50, 64)):  # frames of other sizes than the training's 64 points
        f = tmp_path / f"frame{t}.npy"
        np.save(f, rng.uniform(-5, 5, (n, 4)).astype(np.float32))
        files.append(str(f))
    assert main(["predict", "--checkpoint", str(out / "last.pt"), "--input", *files, "--output", str(tmp_path / "p.npz")]) == 0
    with np.load(tmp_path / "p.npz") as z:
        assert z["flow"].shape == (50, 3) and np.isfinite(z["flow"]).all()  # every point of the reference frame
        assert np.array_equal(z["points"], np.load(files[1])[:, :3])


@pytest.mark.slow
def test_eval_chained_flow_with_backward_flows_estimated_by_icp(tmp_path, capsys):
    out = _train(tmp_path, "flow", "model.grouping=chained")
    assert main(["eval", "--checkpoint", str(out / "best.pt"), "--split", "val", "--output", str(tmp_path / "g.json")]) == 0
    assert main(["eval", "--checkpoint", str(out / "best.pt"), "--split", "val", "--backward-flow", "icp",
                 "--output", str(tmp_path / "i.json")]) == 0
    assert "backward flows by icp" in capsys.readouterr().out
    given, est = (json.loads((tmp_path / f).read_text()) for f in ("g.json", "i.json"))
    assert given["backward_flow"] == "given" and est["backward_flow"] == "icp"
    assert np.isfinite(est["metrics"]["epe"]) and est["metrics"]["epe"] != given["metrics"]["epe"]


def test_predict_segmentation_labels_every_point(tmp_path):
    out = _train(tmp_path, "seg")
    seq = np.random.default_rng(1).uniform(-8, 8, (3, 100, 3)).astype(np.float32)
    np.savez(tmp_path / "seq.npz", points=seq)
    assert main(["predict", "--checkpoint", str(out / "last.pt"), "--sequence", "--input", str(tmp_path / "seq.npz"),
                 "--output", str(tmp_path / "labels.npz")]) == 0
    with np.load(tmp_path / "labels.npz") as z:
        assert z["labels"].shape == (100,) and z["labels_0"].shape == (100,) and z["labels"].max() < 8


def test_cli_errors_name_the_problem(tmp_path, capsys):
    assert main(["train", "--preset", "seg-synthetic-quick", "train.epoch=2"]) == 1
    assert "unknown config key 'train.epoch'" in capsys.readouterr().err
    assert main(["train"]) == 2
    assert main(["eval", "--checkpoint", str(tmp_path / "none.pt")]) == 1
    assert "does not exist" in capsys.readouterr().err
    out = _train(tmp_path, "cls")
    f = tmp_path / "frame.npy"
    np.save(f, np.random.default_rng(0).uniform(-1, 1, (10, 3)).astype(np.float32))
    assert main(["predict", "--checkpoint", str(out / "last.pt"), "--input", str(f), "--output", str(tmp_path / "x.npz")]) == 1
    assert "trained on 4 frame(s); got 1 frame(s)" in capsys.readouterr().err
    np.save(f, np.zeros((10, 3), np.float32))  # every point at the origin: a sensor's "no return"
    assert main(["predict", "--checkpoint", str(out / "last.pt"), "--input", str(f), "--output", str(tmp_path / "x.npz")]) == 1
    assert "holds no valid point (every point is NaN, inf or at the origin)" in capsys.readouterr().err
    bad = tmp_path / "bad.bin"
    bad.write_bytes(np.zeros(7, np.float32).tobytes())
    assert main(["predict", "--checkpoint", str(out / "last.pt"), "--input", *[str(bad)] * 4, "--output", str(tmp_path / "y.npz")]) == 1
    assert "not a multiple of 4" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "y.npz").exists()


def test_predict_classification(tmp_path):
    out = _train(tmp_path, "cls")
    frames = []
    for t in range(4):
        f = tmp_path / f"f{t}.bin"
        np.random.default_rng(t).uniform(0, 3, (40, 4)).astype("<f4").tofile(f)
        frames.append(str(f))
    assert main(["predict", "--checkpoint", str(out / "last.pt"), "--input", *frames, "--output", str(tmp_path / "c.npz")]) == 0
    with np.load(tmp_path / "c.npz") as z:
        assert z["probabilities"].shape == (14,) and abs(z["probabilities"].sum() - 1) < 1e-5
        assert int(z["label"]) == int(np.argmax(z["probabilities"]))
    state = torch.load(out / "last.pt", weights_only=True)
    assert state["config"]["task"] == "cls"


def test_overrides_may_follow_options(tmp_path, capsys):
    """`train --preset P a=1 --out D b=2`: both overrides apply, in their order."""
    out = tmp_path / "run"
    rc = main(["train", "--preset", "seg-synthetic-quick", "train.epochs=1", "--out", str(out), "log.progress=never",
               "data.train_size=4", "data.val_size=2", "data.test_size=2", "data.params.num_points=64",
               "model.npoints=[32,16,8,4]", "train.batch_size=2", "log.tensorboard=false", "train.max_steps=1"])
    assert rc == 0
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["train"]["epochs"] == 1 and cfg["log"]["progress"] == "never" and cfg["data"]["train_size"] == 4
    with pytest.raises(SystemExit):
        main(["train", "--preset", "seg-synthetic-quick", "--out", str(out), "--bogus"])
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["--version"], ["--help"], ["train", "--help"], ["data", "prepare", "--help"],
                                  ["reproduce", "--help"], ["export", "--help"], ["reproduce", "toy", "--help"],
                                  ["reproduce", "synthetic", "--task", "seg", "-h"], ["reproduce", "flow-ladder", "--help"],
                                  ["reproduce", "paper", "--help"], ["bench", "ops", "--help"]])
def test_version_and_help_answer_without_importing_torch(args):
    """`meteornet --version`, `--help` and every verb's `--help` read no more than the argument
    parser needs: torch (seconds to import) is not among it."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "meteornet", *args], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    assert "meteornet.cli.parser" in imported and "torch" not in imported and "numpy" not in imported
    if args == ["--version"]:  # the real process prints what main() prints
        from meteornet import __version__

        assert r.stdout.strip() == f"meteornet {__version__}"


def test_the_targets_parsers_name_what_their_modules_hold():
    """The torch-free parsers of ``reproduce <target>`` offer the grids, tables and rungs the
    targets have, and describe each target by its module's first paragraph."""
    from meteornet.reproduce import flow_ladder, options, paper_tables, synthetic, toy

    assert options.TASKS == tuple(synthetic.GRIDS) and options.TABLES == tuple(paper_tables.TABLES)
    assert options.RUNGS == tuple(flow_ladder.RUNGS)
    assert options.parser("toy").description == toy.__doc__.split("\n\n")[0]
    assert options.wants_help(["--quick", "-h"]) and not options.wants_help(["--", "-h"]) and not options.wants_help([])


@pytest.mark.slow
def test_import_meteornet_still_registers_the_ops():
    """The verbs that run register the ops, and so does ``import meteornet`` anywhere else (a
    torch.export program loads after it)."""
    import subprocess
    import sys

    code = "import sys, meteornet, torch; print('meteornet.ops' in sys.modules, hasattr(torch.ops.meteornet, 'ball_query'))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.stdout.split() == ["True", "True"], r.stderr[-2000:]
