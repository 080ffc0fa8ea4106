import csv

import pytest
import torch

from meteornet.cli import main
from meteornet.data.generated.toy import toy_splits
from meteornet.reproduce.toy import ToyConfig, train_one


@pytest.mark.slow
def test_meteornet_toy_learns_the_task():
    """The paper's property: MeteorNet-toy separates all four speeds (paper: 100 % train and
    validation accuracy), at 1 and at 2 threads. Not a tuned budget: training runs until it
    fits the training set (at most 80 epochs; it took 20-25 when measured, the float sums
    differing with the thread count), then the validation set must be separated too."""
    train, val = toy_splits(0)
    threads = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            row = train_one("meteornet_toy", None, train, val, ToyConfig(epochs=80, until=100.0), seed=0)
            assert row["train_acc"] == 100.0 and row["val_acc"] >= 99.0, (n, row)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_cli_writes_the_table(tmp_path, capsys):
    out = tmp_path / "toy"
    assert main(["reproduce", "toy", "--grids", "10", "--epochs", "1", "--seeds", "0", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| grid size | FaF-toy (ours) | FaF-toy (paper)" in text and "| 10 |" in text
    rows = list(csv.DictReader(open(out / "toy_results.csv")))
    assert [r["model"] for r in rows] == ["meteornet_toy", "faf_toy", "minknet_toy"]
    assert all(0 <= float(r["val_acc"]) <= 100 for r in rows)
    assert (out / "toy_table.md").read_text().startswith("Accuracy %")
    assert not list(out.glob("*.tmp"))


@pytest.mark.slow
def test_progress_bars_show_the_table_and_the_epochs(tmp_path, capsys):
    out = tmp_path / "toy"
    assert main(["reproduce", "toy", "--grids", "10", "--epochs", "2", "--seeds", "0", "--out", str(out),
                 "--progress", "always"]) == 0
    cap = capsys.readouterr()
    assert "toy table: 100%" in cap.err and "3/3" in cap.err  # the jobs of the table, with tqdm's ETA
    assert "seed 0 faf_toy grid 10.0" in cap.err and "epoch" in cap.err and "loss=" in cap.err
    assert any(ln.startswith("seed 0 meteornet_toy ") and " train " in ln for ln in cap.out.splitlines())  # results above the bars
    assert "| grid size |" in cap.out


@pytest.mark.slow
def test_finished_jobs_are_written_at_once_and_skipped_on_a_rerun(tmp_path, capsys, monkeypatch):
    """An interrupt loses only the job under way: each finished job is on disk, and a rerun
    with the same configuration reads it back instead of training it again."""
    import meteornet.reproduce.toy as toy

    out = tmp_path / "toy"
    args = ["reproduce", "toy", "--grids", "10", "--epochs", "1", "--seeds", "0", "--out", str(out)]
    real = toy.train_one
    calls = []

    def interrupted(name, *a, **k):
        if name == "minknet_toy":
            raise KeyboardInterrupt
        calls.append(name)
        return real(name, *a, **k)

    monkeypatch.setattr(toy, "train_one", interrupted)
    assert main(args) == 130  # Ctrl-C: one line, exit 130
    assert "meteornet reproduce: interrupted; every run and table written so far is complete" in capsys.readouterr().err
    assert sorted(p.name for p in (out / "jobs").iterdir()) == ["faf_toy_grid10.0_seed0.json", "meteornet_toy_grid-_seed0.json"]
    monkeypatch.setattr(toy, "train_one", lambda name, *a, **k: calls.append(name) or real(name, *a, **k))
    calls.clear()
    assert main(args) == 0
    assert calls == ["minknet_toy"]  # the two finished jobs were read back
    text = capsys.readouterr().out
    assert "finished before" in text and "training 1 epochs" in text
    # another configuration does not reuse them
    calls.clear()
    other = ["reproduce", "toy", "--grids", "10", "--epochs", "2", "--seeds", "0", "--out", str(out)]
    assert main(other) == 0 and calls == ["meteornet_toy", "faf_toy", "minknet_toy"]


@pytest.mark.slow
def test_faf_toy_repeats_exactly_on_one_thread_and_restores_the_threads():
    train, val = toy_splits(0, 400, 100)
    cfg = ToyConfig(epochs=3)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        a = train_one("faf_toy", 10.0, train, val, cfg, 0)
        b = train_one("faf_toy", 10.0, train, val, cfg, 0)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)
    assert (a["train_acc"], a["val_acc"]) == (b["train_acc"], b["val_acc"])
