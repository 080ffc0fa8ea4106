"""A run folder belongs to one run at a time (an OS lock, tested with real processes), a
resume keeps the configuration its checkpoints were trained with, and a refused run writes
nothing."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from meteornet.cli import main
from meteornet.config import as_run_config
from meteornet.engine.run_folder import RunFolderBusy, RunLock, config_changes, holder
from meteornet.engine.runs import find_runs
from meteornet.engine.trainer import fit

from ..cli_helpers import run_cli
from .helpers import TINY, tiny_config, tiny_overrides

REPO = Path(__file__).resolve().parents[2]


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _train_args(out: Path, *more: str) -> list[str]:
    return [sys.executable, "-m", "meteornet", "train", "--preset", TINY["seg"][0], "--out", str(out),
            *tiny_overrides("seg", *more)]


def _wait_for(cond, timeout=120.0):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.05)


@pytest.mark.slow
def test_two_processes_never_share_a_run_folder(tmp_path):
    """A run holds its folder: a second `meteornet train` into it (one with another lr), its
    --resume and an eval of its checkpoints are refused in one line naming the process; after a
    kill -9 the lock is gone and --resume continues."""
    out = tmp_path / "dup"
    first = subprocess.Popen(_train_args(out, "train.epochs=400", "train.checkpoint_every=1", "train.threads=1"),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        _wait_for(lambda: holder(out) is not None and (out / "last.pt").exists())
        assert f"process {first.pid}" in holder(out)
        # the refusals, read from main() in this process: the lock is the other process's
        for extra in (["train.lr=0.01"], ["--resume"]):
            r = run_cli(*_train_args(out, "train.epochs=400", "train.threads=1", *extra)[3:])
            assert r.returncode == 1, r.stderr
            err = r.stderr.strip().splitlines()
            assert len(err) == 1 and "Traceback" not in r.stderr
            assert f"{out} is in use by process {first.pid} (meteornet train" in err[0] and "choose another --out" in err[0]
        r = run_cli("eval", "--checkpoint", out / "last.pt")
        assert r.returncode == 1 and f"is being written by process {first.pid}" in r.stderr
        cfg = yaml.safe_load((out / "config.yaml").read_text())
        assert cfg["train"]["lr"] == tiny_config("seg", out)["train"]["lr"]  # the refused run wrote nothing
        listed = run_cli("runs", tmp_path)
        assert "running (process" in listed.stdout
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=60)
    assert holder(out) is None  # the OS released it with the process; the stale file blocks nothing
    assert (out / ".lock").exists()
    resumed = subprocess.Popen(_train_args(out, "train.epochs=400", "train.checkpoint_every=1", "train.threads=1")
                               + ["--resume"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        for line in resumed.stdout:
            if line.startswith("resuming "):
                break
        else:
            raise AssertionError(resumed.stderr.read())
    finally:
        resumed.send_signal(signal.SIGKILL)
        resumed.wait(timeout=60)


def test_the_lock_in_one_process(tmp_path):
    lock = RunLock(tmp_path / "run", "meteornet train --test")
    assert holder(tmp_path / "run") is None and not (tmp_path / "run").exists()  # asking writes nothing
    with lock:
        # flock locks belong to an open file: a second lock in this very process is refused too
        with pytest.raises(RunFolderBusy, match=rf"in use by process {os.getpid()} \(meteornet train --test, since"):
            RunLock(tmp_path / "run").acquire()
        record = json.loads((tmp_path / "run" / ".lock").read_text())
        assert record["pid"] == os.getpid() and record["command"] == "meteornet train --test"
    assert holder(tmp_path / "run") is None
    with RunLock(tmp_path / "run"):  # released: taken again at once
        pass


def test_a_changed_key_on_resume_is_refused_with_old_and_new(tmp_path):
    out = tmp_path / "run"
    fit(tiny_config("seg", out, "train.epochs=1"))
    before = _files(out)
    for key, old, new in (("train.lr", None, "0.1"), ("model.dropout", 0.5, "0.3"), ("seed", 0, "3")):
        with pytest.raises(ValueError) as e:
            fit(tiny_config("seg", out, "train.epochs=1", f"{key}={new}"), resume=True)
        msg = str(e.value)
        assert f"{key}: " in msg and f"-> {yaml.safe_load(new)!r}" in msg, msg
        assert "missing" not in msg  # a key the checkpoint predates is its default, not "missing"
    assert _files(out) == before  # nothing rewritten: config.yaml, results.json and checkpoints match


def test_resuming_a_finished_run_trains_and_rewrites_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    first = fit(tiny_config("seg", out, "train.epochs=1"))
    before = _files(out)
    again = fit(tiny_config("seg", out, "train.epochs=1", "log.csv=false"), resume=True)
    assert "has finished its 1 epoch(s): nothing to train, nothing rewritten" in capsys.readouterr().out
    assert again == json.loads((out / "results.json").read_text()) and again["metrics"] == first["metrics"]
    assert _files(out) == before


def test_more_epochs_on_resume_are_recorded_with_their_epoch(tmp_path, capsys):
    out = tmp_path / "run"
    fit(tiny_config("seg", out, "train.epochs=1"))
    res = fit(tiny_config("seg", out, "train.epochs=2"), resume=True)
    assert "resuming with changes from epoch 2: train.epochs: 1 -> 2" in capsys.readouterr().out
    assert res["epochs_done"] == 2 and res["resumes"] == [{"epoch": 1, "step": 2, "changes": {"train.epochs": [1, 2]}}]
    assert yaml.safe_load((out / "config.yaml").read_text())["train"]["epochs"] == 2
    assert torch.load(out / "last.pt", weights_only=True)["extra"]["resumes"] == res["resumes"]


def test_config_changes_fill_in_defaults():
    a = tiny_config("seg", Path("x"))
    b = json.loads(json.dumps(a))
    assert "dropout" not in a["model"]  # a model option left at its registered default
    del b["train"]["lr_min"]  # a key a checkpoint may predate: its default
    assert config_changes(b, as_run_config(a)) == {}
    a["model"]["dropout"] = 0.1
    assert config_changes(b, as_run_config(a)) == {"model.dropout": (None, 0.1)}  # None: the fidelity's default (0.5 for the package network)


def test_a_refused_run_writes_nothing(tmp_path, capsys):
    out = tmp_path / "typo"
    assert main(["train", "--preset", "seg-synthetic-quick", "model.npoints=[32,16]", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "4 entries needed, npoints has 2" in err
    assert not out.exists()
    f = tmp_path / "pred.npz"
    f.write_bytes(b"x")
    assert main(["train", "--preset", "seg-synthetic-quick", "--out", str(f), *tiny_overrides("seg")]) == 1
    assert f"the run folder {f} is a file; choose another --out" in capsys.readouterr().err


def test_dry_run_prints_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "dry"
    assert main(["train", "--preset", "seg-synthetic-quick", "--out", str(out), "--dry-run", *tiny_overrides("seg")]) == 0
    text = capsys.readouterr().out
    assert "# resolved configuration" in text and "# model: meteornet_seg_s, 3,624 parameters" in text
    assert "# dry run: nothing written" in text and not out.exists()


def test_runs_lists_finished_and_interrupted_runs(tmp_path, capsys):
    fit(tiny_config("seg", tmp_path / "a", "train.epochs=1"))
    fit(tiny_config("seg", tmp_path / "b", "train.max_steps=3"))  # stops in epoch 2: resumable
    (tmp_path / "b" / "results.json").unlink()
    (tmp_path / "c").mkdir()  # not a run folder
    runs = {Path(r["folder"]).name: r for r in find_runs(tmp_path)}
    assert set(runs) == {"a", "b"}
    assert runs["a"]["status"] == "finished" and runs["a"]["epochs_done"] == 1 and runs["a"]["best_metric"] == "miou"
    assert runs["b"]["status"] == "interrupted" and runs["b"]["epochs_done"] == 1
    capsys.readouterr()
    assert main(["runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["folder", "name", "model", "epochs", "best", "status"]
    assert any(ln.startswith(str(tmp_path / "a")) and "1/1" in ln and "finished" in ln and "miou 0." in ln for ln in out)
    assert any(ln.startswith(str(tmp_path / "b")) and "1/2" in ln and "interrupted" in ln for ln in out)
    assert main(["runs", str(tmp_path / "c")]) == 0 and "no run folders" in capsys.readouterr().out
    assert main(["runs", str(tmp_path / "none")]) == 1 and "does not exist" in capsys.readouterr().err


def test_the_configuration_becomes_typed_once_per_run(tmp_path, monkeypatch):
    """fit makes the typed RunConfig once and hands it down: no builder (task, model, data,
    schedules, the run folder) types the dict again. A resume types one more: the checkpoint's
    stored dict, at the disk boundary."""
    from meteornet.config import RunConfig

    real = RunConfig.from_dict.__func__
    calls = []

    def counting(cls, cfg):
        calls.append(cfg)
        return real(cls, cfg)

    monkeypatch.setattr(RunConfig, "from_dict", classmethod(counting))
    out = tmp_path / "run"
    fit(tiny_config("seg", out, "train.epochs=1"))
    assert len(calls) == 1
    calls.clear()
    fit(tiny_config("seg", out, "train.epochs=2"), resume=True)
    assert len(calls) == 2
    assert any(c["train"]["epochs"] == 1 for c in calls)  # the checkpoint's own configuration


def test_fit_takes_the_typed_configuration_too(tmp_path):
    cfg = tiny_config("seg", tmp_path / "dict", "train.epochs=1", "train.threads=1", "train.deterministic=true")
    a = fit(cfg)
    b = fit(as_run_config(tiny_config("seg", tmp_path / "typed", "train.epochs=1", "train.threads=1",
                                      "train.deterministic=true")))
    assert a["metrics"] == b["metrics"]
    assert yaml.safe_load((tmp_path / "typed" / "config.yaml").read_text())["train"] == \
        yaml.safe_load((tmp_path / "dict" / "config.yaml").read_text())["train"]
