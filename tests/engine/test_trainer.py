import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from meteornet.config import as_run_config
from meteornet.engine import load_checkpoint
from meteornet.engine.build import EpochSampler, bn_momentum, build_model, lr_factor
from meteornet.engine.trainer import NonFiniteLossError, fit
from meteornet.tasks import SceneFlow

from .helpers import same_weights, tiny_config, tiny_overrides, weights

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.parametrize("task", ["flow", "seg", "cls"])
def test_fit_writes_a_complete_run(tmp_path, task):
    out = tmp_path / "run"
    res = fit(tiny_config(task, out))
    for name in ("config.yaml", "last.pt", "best.pt", "history.csv", "results.json"):
        assert (out / name).is_file(), name
    assert yaml.safe_load((out / "config.yaml").read_text())["task"] == task
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert all(math.isfinite(float(r["train_loss"])) for r in rows)
    saved = json.loads((out / "results.json").read_text())
    assert json.dumps(saved["metrics"]) == json.dumps(res["metrics"])
    main = {"flow": "epe", "seg": "miou", "cls": "seq_acc"}[task]
    assert math.isfinite(saved["metrics"][main])
    raw = torch.load(out / "last.pt", weights_only=True)  # plain data only
    assert raw["epoch"] == 2 and raw["extra"]["step_in_epoch"] == 0 and len(raw["extra"]["history"]) == 2
    assert raw["config"]["model"]["name"] == tiny_config(task, out)["model"]["name"]


def test_a_folder_holding_a_run_is_not_overwritten(tmp_path):
    cfg = tiny_config("seg", tmp_path / "run", "train.epochs=1")
    fit(cfg)
    before = (tmp_path / "run" / "last.pt").read_bytes()
    with pytest.raises(FileExistsError, match="already holds a run"):
        fit(cfg)
    assert (tmp_path / "run" / "last.pt").read_bytes() == before


@pytest.mark.slow
def test_resume_mid_epoch_ends_with_the_uninterrupted_weights(tmp_path):
    more = ("train.deterministic=true", "train.checkpoint_every=1", "data.augment={rotate_z: 30, scale: [0.9, 1.1]}")
    fit(tiny_config("seg", tmp_path / "a", *more))
    fit(tiny_config("seg", tmp_path / "b", *more, "train.max_steps=3"))  # stops in epoch 2, step 1 of 2
    state = torch.load(tmp_path / "b" / "last.pt", weights_only=True)
    assert (state["epoch"], state["extra"]["step_in_epoch"], state["step"]) == (1, 1, 3)
    assert not same_weights(weights(tmp_path / "a" / "last.pt"), state["model"])
    before = state["extra"]["epoch_seconds"]
    assert before > 0
    fit(tiny_config("seg", tmp_path / "b", *more), resume=True)
    # the resumed epoch's time counts the part before the interruption too
    assert float(list(csv.DictReader((tmp_path / "b" / "history.csv").open()))[1]["seconds"]) >= before
    assert same_weights(weights(tmp_path / "a" / "last.pt"), weights(tmp_path / "b" / "last.pt"))
    ha = list(csv.DictReader((tmp_path / "a" / "history.csv").open()))
    hb = list(csv.DictReader((tmp_path / "b" / "history.csv").open()))
    assert [r["train_loss"] for r in ha] == [r["train_loss"] for r in hb]


def test_resume_refuses_another_model(tmp_path):
    fit(tiny_config("seg", tmp_path / "run", "train.epochs=1"))
    before = {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir() if p.is_file()}
    other = tiny_config("seg", tmp_path / "run", "model.npoints=[32,16,8,2]")
    with pytest.raises(ValueError, match=r"model\.npoints"):
        fit(other, resume=True)
    # a refused resume writes nothing: config.yaml still describes the checkpoints beside it
    assert {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir() if p.is_file()} == before
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        fit(tiny_config("seg", tmp_path / "none"), resume=True)
    assert not (tmp_path / "none").exists()  # --resume on a folder that never ran creates nothing


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    cfg = tiny_config("flow", tmp_path / "run", "train.checkpoint_every=1")
    calls = {"n": 0}
    real = SceneFlow.loss

    def loss(self, out, batch):
        calls["n"] += 1
        value = real(self, out, batch)
        return value * float("nan") if calls["n"] == 3 else value

    monkeypatch.setattr(SceneFlow, "loss", loss)
    with pytest.raises(NonFiniteLossError, match=r"loss is nan at epoch 2, step 1 .*last good checkpoint .*last\.pt is kept"):
        fit(cfg)
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert state["step"] == 2  # the checkpoint of step 2 survived, nothing was written after
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())


def test_lr_schedule_is_the_originals():
    from meteornet.config import TrainConfig

    cfg = TrainConfig(batch_size=8, lr=1e-3, lr_decay=0.7, decay_samples=200_000, lr_min=1e-5)
    assert lr_factor(0, cfg) == 1.0
    assert lr_factor(24_999, cfg) == 1.0  # 199,992 samples
    assert lr_factor(25_000, cfg) == pytest.approx(0.7)
    assert lr_factor(75_000, cfg) == pytest.approx(0.7**3)
    assert lr_factor(10**7, cfg) == pytest.approx(1e-2)  # clipped at lr_min / lr
    assert lr_factor(12_500, cfg, world_size=2) == pytest.approx(0.7)  # samples count over all processes


def test_warmup_multistep_is_p4transformers_schedule():
    """WarmupMultiStepLR of hehefan/P4Transformer scheduler.py, stepped per iteration with
    warmup_iters = warmup_epochs x len(loader), milestones x len(loader), warmup_factor 1e-5:
    factor = 1e-5 (1 - a) + a with a = step / warmup_iters during the warm-up, then
    gamma ** bisect_right(milestones, step)."""
    from meteornet.config import TrainConfig

    cfg = TrainConfig(lr=0.01, lr_schedule="warmup_multistep", warmup_epochs=2, lr_milestones=[3, 5], lr_decay=0.1)
    assert lr_factor(0, cfg, steps_per_epoch=10) == pytest.approx(1e-5)
    assert lr_factor(5, cfg, steps_per_epoch=10) == pytest.approx(1e-5 * 0.75 + 0.25)
    assert lr_factor(19, cfg, steps_per_epoch=10) == pytest.approx(1e-5 * 0.05 + 0.95)
    assert lr_factor(20, cfg, steps_per_epoch=10) == 1.0
    assert lr_factor(29, cfg, steps_per_epoch=10) == 1.0
    assert lr_factor(30, cfg, steps_per_epoch=10) == pytest.approx(0.1)
    assert lr_factor(50, cfg, steps_per_epoch=10) == pytest.approx(0.01)
    assert lr_factor(10**6, cfg, steps_per_epoch=10) == pytest.approx(0.01)  # no floor: the released has none


def test_bad_milestones_and_optimizers_are_refused_by_name():
    from meteornet.config import ConfigError, resolve_config

    with pytest.raises(ConfigError, match=r"train.lr_milestones must be epochs >= 0 in increasing order, got \[30, 20\]"):
        resolve_config(preset="action-synthetic-quick", overrides=["train.lr_milestones=[30,20]"])
    with pytest.raises(ConfigError, match="train.optimizer"):
        resolve_config(preset="action-synthetic-quick", overrides=["train.optimizer=rmsprop"])


def test_bn_momentum_schedule_is_the_originals():
    """TF bn_decay = min(0.99, 1 - 0.5 * 0.5^(samples // decay_step)); PyTorch momentum = 1 - decay."""
    from meteornet.config import TrainConfig

    cfg = TrainConfig(batch_size=16, decay_samples=200_000, bn_momentum="original")
    assert bn_momentum(0, cfg) == 0.5
    assert bn_momentum(12_499, cfg) == 0.5  # 199,984 samples
    assert bn_momentum(12_500, cfg) == 0.25
    assert bn_momentum(12_500 * 5, cfg) == pytest.approx(0.5**6)
    assert bn_momentum(10**7, cfg) == 0.01  # TF's clip at 0.99
    assert bn_momentum(6_250, cfg, world_size=2) == 0.25
    assert bn_momentum(5, TrainConfig(batch_size=8, decay_samples=1, bn_momentum=0.3)) == 0.3


def test_bn_momentum_reaches_every_batchnorm(tmp_path):
    """Momentum 0 leaves every running statistic at its initial value; the schedule moves them."""
    stats = {}
    for m in (0, "original"):
        cfg = tiny_config("flow", tmp_path / str(m), f"train.bn_momentum={m}", "train.max_steps=2")
        fit(cfg)
        w = weights(tmp_path / str(m) / "last.pt")
        stats[m] = {k: v for k, v in w.items() if k.endswith("running_mean")}
        assert stats[m]
    assert all(torch.equal(v, torch.zeros_like(v)) for v in stats[0].values())
    assert all(not torch.equal(v, torch.zeros_like(v)) for v in stats["original"].values())


def test_epoch_sampler_is_a_function_of_seed_and_epoch_and_skips():
    data = list(range(23))
    s = EpochSampler(data, 1, 0, shuffle=True, seed=5, drop_last=True)
    s.set_epoch(3)
    a = list(s)
    assert len(a) == 23 and sorted(i for i, _ in a) == data and all(e == 3 for _, e in a)
    assert list(s) == a
    s.set_epoch(4)
    assert [i for i, _ in s] != [i for i, _ in a]
    s.set_epoch(3)
    s.start = 8
    assert list(s) == a[8:] and len(s) == 15
    shards = [list(EpochSampler(data, 2, r, shuffle=True, seed=5, drop_last=True)) for r in range(2)]
    assert not {i for i, _ in shards[0]} & {i for i, _ in shards[1]} and len(shards[0]) == len(shards[1]) == 11


def test_build_model_checks_frames():
    cfg = tiny_config("flow", Path("unused"), "model.name=flownet3d")
    with pytest.raises(ValueError, match="flownet3d takes 2 frame"):
        build_model(as_run_config(cfg))
    cfg = tiny_config("seg", Path("unused"), "model.num_frames=2")
    with pytest.raises(ValueError, match="model.num_frames=2 disagrees with num_frames=3"):
        build_model(as_run_config(cfg))
    # the model's registered facts, not its name, say what it serves and how many frames it takes
    cfg = tiny_config("seg", Path("unused"), "model.name=pointnet2_seg", "model.mlps=[[8,8],[8,16],[16,16],[16,16]]")
    with pytest.raises(ValueError, match="pointnet2_seg takes 1 frame"):
        build_model(as_run_config(cfg))
    # refused once, when the configuration is resolved
    with pytest.raises(ValueError, match="model meteornet_cls serves the cls task; the configuration's task is seg"):
        tiny_config("seg", Path("unused"), "model.name=meteornet_cls", "model.npoints=[32,16,8]",
                    "model.mlps=[[8,8],[8,16],[16,16],[16,32]]")


def _train_overrides(*more: str) -> list[str]:
    """The dotted overrides of the process tests' run (on top of ``TINY["seg"]``'s preset)."""
    from .helpers import TINY

    return [*TINY["seg"][1], "data.train_size=16", "data.val_size=4", "data.test_size=4", "train.epochs=2",
            "train.batch_size=2", "log.progress=never", "log.tensorboard=false", "train.deterministic=true",
            "train.threads=1", "train.checkpoint_every=1", *more]


def _train_cmd(out: Path, *more: str) -> list[str]:
    from .helpers import TINY

    return [sys.executable, "-m", "meteornet", "train", "--preset", TINY["seg"][0], "--out", str(out),
            *_train_overrides(*more)]


def _train_config(out: Path, *more: str) -> dict:
    """The configuration ``_train_cmd(out, *more)`` runs, for the runs that need no process of
    their own (the command line's ``train`` is ``fit`` of it; ``train.threads=1`` as
    ``OMP_NUM_THREADS=1`` there)."""
    from meteornet.config import resolve_config

    from .helpers import TINY

    return resolve_config(preset=TINY["seg"][0], overrides=[*_train_overrides(*more), f"out_dir={out}"])


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1"}


@pytest.mark.slow
def test_sigkill_mid_epoch_then_resume_matches_an_uninterrupted_run(tmp_path):
    fit(_train_config(tmp_path / "full"))  # the uninterrupted run (in this process: only the killed one needs its own)
    proc = subprocess.Popen(_train_cmd(tmp_path / "killed"), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = tmp_path / "killed" / "last.pt"
    deadline = time.time() + 300
    try:
        while time.time() < deadline:  # kill it once it has checkpointed mid-way through epoch 1
            if last.exists():
                try:
                    st = torch.load(last, weights_only=True)
                except Exception:  # noqa: BLE001 - never happens with atomic writes; retry anyway
                    st = None
                if st is not None and st["step"] >= 3:
                    break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    st = torch.load(last, weights_only=True)
    assert proc.returncode == -signal.SIGKILL
    assert st["step"] < 16, "the run finished before it was killed; the test did not test anything"
    where = (st["epoch"], st["extra"]["step_in_epoch"], st["step"])
    fit(_train_config(tmp_path / "killed"), resume=True)
    assert same_weights(weights(tmp_path / "full" / "last.pt"), weights(last)), f"resumed at (epoch, step in epoch, step) {where}"


@pytest.mark.slow
def test_torchrun_two_processes_match_one_process(tmp_path):
    """DDP (gloo, 2 CPU processes, batch 2 each, BatchNorm statistics over both) against one
    process with batch 4 on the same samples per step. They compute the same gradients up
    to the order of float sums; Adam's first steps are +-lr wherever a gradient is far from
    its eps, so a near-zero gradient whose sign flips with that order moves its weight the
    other way (measured: 5.6 % of the update norm after 4 steps). A process that saw only
    half of each batch differs by more than the update itself (107 %)."""
    def more(batch, *extra):  # dropout masks would differ between any two runs
        return (f"train.batch_size={batch}", "train.epochs=1", "train.checkpoint_every=0", "model.dropout=0", *extra)

    runs = {"ddp": (2, 2), "single": (1, 4), "half": (1, 2)}
    for name, (nproc, batch) in runs.items():
        extra = more(batch, *(("train.max_steps=4",) if name == "half" else ()))
        if nproc == 1:  # one process: this one
            fit(_train_config(tmp_path / name, *extra))
        else:
            cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}",
                   "-m", "meteornet", *_train_cmd(tmp_path / name, *extra)[3:]]
            r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
            assert r.returncode == 0, r.stderr[-3000:]
            assert "FutureWarning" not in r.stderr, r.stderr[-3000:]  # no deprecated collective in the synced BatchNorm
        assert torch.load(tmp_path / name / "last.pt", weights_only=True)["step"] == 4
    w = {n: weights(tmp_path / n / "last.pt") for n in runs}
    state = torch.load(tmp_path / "single" / "last.pt", weights_only=True)
    torch.manual_seed(state["config"]["seed"])  # the initial weights, as fit builds them
    w0 = build_model(as_run_config(state["config"])).state_dict()

    def delta(a, b):
        keys = [k for k in a if a[k].is_floating_point() and "running" not in k]
        return torch.cat([(a[k] - b[k]).flatten() for k in keys])

    step = delta(w["single"], w0).norm()
    gap_ddp = delta(w["ddp"], w["single"]).norm() / step
    gap_half = delta(w["half"], w["single"]).norm() / step
    print(f"update norm {float(step):.4g}, DDP gap {float(gap_ddp):.4f}, half-batch gap {float(gap_half):.4f}")
    assert step > 0
    assert gap_ddp < 0.15, gap_ddp
    assert gap_ddp < 0.15 * gap_half, (gap_ddp, gap_half)


def test_tensorboard_events_are_written(tmp_path):
    pytest.importorskip("tensorboard")  # in the [test] extra
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    fit(tiny_config("seg", tmp_path / "run", "log.tensorboard=true", "train.epochs=1"))
    acc = EventAccumulator(str(tmp_path / "run" / "tb"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert "val/miou" in tags and "epoch/train_loss" in tags


class _Killed(BaseException):
    """Stands for kill -9 right after a write: nothing after it runs."""


def _run_state(folder):
    """What a resumed run must reproduce: the files, the checkpoints' weights, optimizer
    state and records, history rows and results (wall-clock seconds left out)."""
    import json

    files = sorted(p.name for p in folder.iterdir() if p.is_file())
    out = {"files": files}
    for name in ("last.pt", "best.pt"):
        ck = torch.load(folder / name, weights_only=True)
        hist = [{k: v for k, v in r.items() if k != "seconds"} for r in ck["extra"]["history"]]
        out[name] = (ck["epoch"], ck["step"], ck["extra"]["best"], ck["extra"].get("best_epoch"), hist,
                     {k: v.clone() for k, v in ck["model"].items()}, ck["optimizer"]["state"])
    out["history"] = [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(open(folder / "history.csv"))]
    res = json.loads((folder / "results.json").read_text())
    out["results"] = {k: v for k, v in res.items() if k not in ("train_seconds", "seconds_per_epoch", "run")}
    return out


def _same_state(a, b):
    assert a["files"] == b["files"] and a["history"] == b["history"] and a["results"] == b["results"]
    for name in ("last.pt", "best.pt"):
        (*ra, wa, oa), (*rb, wb, ob) = a[name], b[name]
        assert ra == rb, name
        assert same_weights(wa, wb), name
        assert oa.keys() == ob.keys() and all(torch.equal(oa[k][s], ob[k][s]) for k in oa for s in oa[k]), name


@pytest.mark.slow
def test_a_kill_after_any_write_resumes_to_the_uninterrupted_run(tmp_path, monkeypatch):
    """Kill the run right after each of its writes (config.yaml, last.pt / best.pt /
    history.csv of every epoch end, results.json), resume it, and compare with a run never
    interrupted: the same files, weights, records and results. In particular a kill between
    last.pt and best.pt of a best epoch no longer loses best.pt."""
    import meteornet.engine.run_folder as run_folder

    more = ["train.epochs=3", "train.threads=1"]
    ref_dir = tmp_path / "ref"
    fit(tiny_config("seg", ref_dir, *more))
    want = _run_state(ref_dir)
    real_save, real_text = run_folder.save_checkpoint, run_folder.atomic_write_text
    writes = []

    def counting(real):
        def wrapped(path, *a, **k):
            out = real(path, *a, **k)
            writes.append(Path(path).name)
            if len(writes) == kill_at:
                raise _Killed(Path(path).name)
            return out
        return wrapped

    monkeypatch.setattr(run_folder, "save_checkpoint", counting(real_save))
    monkeypatch.setattr(run_folder, "atomic_write_text", counting(real_text))  # config.yaml, history.csv, results.json
    kill_at = 0
    fit(tiny_config("seg", tmp_path / "count", *more))
    sequence = list(writes)
    assert sequence[0] == "config.yaml" and sequence[-1] == "results.json" and "best.pt" in sequence
    assert sequence.count("history.csv") == 3  # every write of the run is a kill point
    for kill_at in range(1, len(sequence) + 1):
        writes.clear()
        folder = tmp_path / f"kill{kill_at}"
        with pytest.raises(_Killed):
            fit(tiny_config("seg", folder, *more))
        writes.clear()
        resume = (folder / "last.pt").exists()  # killed after config.yaml alone: nothing to resume, start again
        saved = kill_at
        kill_at = 0  # the resumed run is not killed
        fit(tiny_config("seg", folder, *more), resume=resume)
        kill_at = saved
        _same_state(_run_state(folder), want)


@pytest.mark.slow
def test_ctrl_c_saves_a_resumable_checkpoint_and_exits_130(tmp_path):
    """SIGINT to `meteornet train`: one line saying how to resume, exit code 130, a last.pt
    that a --resume run continues from to the weights of an uninterrupted run."""
    ref = tmp_path / "ref"
    epochs = 8
    more = (f"train.epochs={epochs}", "train.threads=1")
    fit(tiny_config("seg", ref, *more))
    out = tmp_path / "run"
    args = [sys.executable, "-m", "meteornet", "train", "--preset", "seg-synthetic-quick", "--out", str(out),
            *tiny_overrides("seg", *more)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    for line in proc.stdout:  # wait until the first epoch is done: the signal lands in the second's work
        if line.startswith(f"epoch 1/{epochs}"):
            break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "continue with the same command and --resume" in err
    stopped = torch.load(out / "last.pt", weights_only=True)
    assert 1 <= stopped["epoch"] < epochs, stopped["epoch"]  # stopped mid-run, not after it
    r = subprocess.run([*args, "--resume"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert same_weights(weights(out / "last.pt"), weights(ref / "last.pt"))


def test_best_test_epoch_protocol_chooses_best_pt_on_the_test_split(tmp_path):
    """eval.protocol=best-test-epoch (PSTNet's / P4Transformer's train-msr.py: acc = max(acc,
    evaluate(test))): every epoch is scored on the test split, best.pt is the best of them, and
    results.json and the test line say so; the default validation protocol names its own."""
    import json

    from .helpers import tiny_run

    tiny_run("cls", tmp_path / "b", "train.epochs=3", "eval.protocol=best-test-epoch")
    res = json.loads((tmp_path / "b" / "results.json").read_text())
    assert res["checkpoint_protocol"] == "best-test-epoch (the test split chose the checkpoint)"
    rows = (tmp_path / "b" / "history.csv").read_text().splitlines()
    head = rows[0].split(",")
    col = head.index("val_seq_acc")
    best = max(float(r.split(",")[col]) for r in rows[1:])
    assert res["metrics"]["seq_acc"] == pytest.approx(best)  # the reported figure is the best test epoch's
    tiny_run("cls", tmp_path / "v", "train.epochs=1")
    assert json.loads((tmp_path / "v" / "results.json").read_text())["checkpoint_protocol"] == "validation"
