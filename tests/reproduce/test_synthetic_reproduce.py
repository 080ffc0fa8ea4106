import csv
import json

import numpy as np
import pytest
import torch
import yaml

from meteornet.cli import main
from meteornet.config import resolve_config
from meteornet.data.registry import build_dataset

TINY = ["data.train_size=4", "data.val_size=2", "data.test_size=3", "data.params.num_points=128",
        "model.npoints=[64,16,8,4]", "train.epochs=1", "train.batch_size=2", "train.threads=1"]


def test_unknown_run_is_refused_with_the_known_ones(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "synthetic", "--task", "flow", "--runs", "zero_flow", "flownet_2f", "--out", str(tmp_path)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "unknown run(s) flownet_2f" in err and "flownet3d_2f" in err
    assert not (tmp_path / "quick").exists()


def test_zero_flow_row_is_the_mean_flow_norm_and_partial_reruns_keep_rows(tmp_path, capsys):
    out = tmp_path / "syn"
    assert main(["reproduce", "synthetic", "--task", "flow", "--runs", "zero_flow", "--out", str(out), *TINY]) == 0
    res = json.loads((out / "quick" / "flow" / "zero_flow" / "results.json").read_text())
    # zero flow's EPE is the mean norm of the ground-truth flow over the valid points of the test split
    cfg = resolve_config(preset="flow-synthetic-quick", overrides=[*TINY, "num_frames=2"])
    ds = build_dataset(cfg["data"], "test", 2)
    norms = torch.cat([torch.as_tensor(s["flow"])[torch.as_tensor(s["mask"]).bool()].double().norm(dim=-1)
                       for s in (ds[i] for i in range(len(ds)))])
    assert res["metrics"]["epe"] == pytest.approx(norms.mean().item(), rel=1e-9)

    # a second call that trains another run lists both: finished rows are never dropped
    threads = torch.get_num_threads()
    assert main(["reproduce", "synthetic", "--task", "flow", "--runs", "flownet3d_2f", "--out", str(out), *TINY]) == 0
    assert torch.get_num_threads() == threads  # train.threads=1 held for the run only
    table = (out / "quick" / "flow_table.md").read_text()
    assert "| zero_flow | - | 0 |" in table and "| flownet3d_2f | 2 |" in table
    assert "meteornet_direct_3f" not in table
    rows = list(csv.DictReader(open(out / "quick" / "flow_results.csv")))
    assert [r["run"] for r in rows] == ["zero_flow", "flownet3d_2f"]
    assert [r["frames"] for r in rows] == ["-", "2"] and float(rows[0]["metric_epe"]) == pytest.approx(res["metrics"]["epe"])
    assert not list((out / "quick").glob("*.tmp"))
    # a finished row of other settings (here: other data) is refused by name, never shown as this grid's
    other = [o for o in TINY if not o.startswith("data.params.num_points")] + ["data.params.num_points=96"]
    for run in ("zero_flow", "flownet3d_2f"):
        capsys.readouterr()
        assert main(["reproduce", "synthetic", "--task", "flow", "--runs", run, "--out", str(out), *other]) != 0
        assert (f"{run} holds a finished run of other settings (data.params.num_points: 128 there, 96 now)"
                in capsys.readouterr().err)
    # what a resume may change (here: threads) is no reason
    assert main(["reproduce", "synthetic", "--task", "flow", "--runs", "zero_flow", "--out", str(out), *TINY,
                 "train.threads=2"]) == 0


def test_seeds_train_each_run_once_per_seed_and_summarise(tmp_path, capsys):
    out = tmp_path / "syn"
    argv = ["reproduce", "synthetic", "--task", "flow", "--out", str(out), *TINY, "--runs", "zero_flow", "flownet3d_2f",
            "--seeds", "3", "4"]
    assert main(argv) == 0
    flow = out / "quick" / "flow"
    assert sorted(p.name for p in flow.iterdir()) == ["flownet3d_2f_seed3", "flownet3d_2f_seed4", "zero_flow"]
    r3, r4 = (json.loads((flow / f"flownet3d_2f_seed{k}" / "results.json").read_text()) for k in (3, 4))
    assert r3["metrics"]["epe"] != r4["metrics"]["epe"]  # another seed: other weights, shuffling, augmentation
    assert yaml.safe_load((flow / "flownet3d_2f_seed4" / "config.yaml").read_text())["seed"] == 4
    table = (out / "quick" / "flow_table.md").read_text()
    epes = [r3["metrics"]["epe"], r4["metrics"]["epe"]]
    import statistics
    mean, sd = statistics.fmean(epes), statistics.stdev(epes)
    assert f"| flownet3d_2f | 2 | {mean:.3f} +- {sd:.3f} |" in table
    assert "| flownet3d_2f_seed3 | 2 |" in table and "| zero_flow | - | 0 |" in table
    # a rerun reads the finished seeds back and a run not asked for keeps its seeded rows
    assert main(["reproduce", "synthetic", "--task", "flow", "--out", str(out), *TINY, "--runs", "zero_flow"]) == 0
    assert f"| flownet3d_2f | 2 | {mean:.3f} +- {sd:.3f} |" in (out / "quick" / "flow_table.md").read_text()
    # seeds trained elsewhere join another output folder's table through their results CSV (--with)
    other = tmp_path / "other"
    results = out / "quick" / "flow_results.csv"
    assert main(["reproduce", "synthetic", "--task", "flow", "--out", str(other), *TINY, "--runs", "zero_flow",
                 "--with", str(results)]) == 0
    joined = (other / "quick" / "flow_table.md").read_text()
    assert f"| flownet3d_2f | 2 | {mean:.3f} +- {sd:.3f} |" in joined
    assert joined.split("\n")[4:7] == table.split("\n")[4:7]  # zero_flow (its own), flownet3d_2f_seed3, _seed4
    assert f"Rows read from {results} (--with): flownet3d_2f_seed3, flownet3d_2f_seed4." in joined
    assert not (other / "quick" / "flow" / "flownet3d_2f_seed3").exists()  # read, not trained
    written = list(csv.DictReader(open(other / "quick" / "flow_results.csv")))
    assert [r["run"] for r in written] == ["zero_flow", "flownet3d_2f_seed3", "flownet3d_2f_seed4"]
    assert {r["preset"] for r in written} == {"flow-synthetic-quick"}
    # the same CSV given for another grid, or twice, is refused before anything runs
    for argv2, said in ((["--task", "seg", "--runs", "pointnet2_1f"], "not a results CSV of the seg grid"),
                        (["--task", "flow", "--runs", "flownet3d_2f", "--with", str(results)], "is in both"),
                        (["--task", "flow", "--data", "lidar"], "this grid's is lidar-flow-quick")):  # nothing ray-cast
        capsys.readouterr()
        assert main(["reproduce", "synthetic", "--out", str(tmp_path / "no"), *TINY, "--with", str(results), *argv2]) == 1
        assert said in capsys.readouterr().err
    assert not (tmp_path / "no" / "quick").exists()


def test_repeated_seed_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "synthetic", "--task", "flow", "--seeds", "1", "1", "--out", str(tmp_path)])
    assert e.value.code == 2 and "repeats a seed: 1 1" in capsys.readouterr().err


LIDAR_TINY = ["data.train_size=2", "data.val_size=1", "data.test_size=2", "data.params.num_points=128",
              "data.params.sensor=vlp16", "model.npoints=[64,16,8,4]", "train.epochs=1", "train.batch_size=2",
              "train.threads=1"]


@pytest.mark.slow
def test_lidar_flow_grid_has_the_ego_motion_baseline_and_scores_moving_points(tmp_path, capsys):
    pytest.importorskip("trimesh")
    out = tmp_path / "lidar"
    argv = ["reproduce", "synthetic", "--data", "lidar", "--task", "flow", "--jobs", "2", "--out", str(out), *LIDAR_TINY,
            "--runs", "zero_flow", "mean_flow", "ego_flow", "meteornet_chained_3f", "meteornet_chained_3f_icpflows"]
    assert main(argv) == 0
    assert "5 items of 4 frames ready in" in capsys.readouterr().out
    quick = out / "quick"
    cache = quick / "data-cache"
    files = sorted(p.name for p in cache.rglob("*.npz"))
    assert len(files) == 5  # 2 + 1 + 2 items, made once, shared by every run
    ego = json.loads((quick / "flow" / "ego_flow" / "results.json").read_text())["metrics"]
    zero = json.loads((quick / "flow" / "zero_flow" / "results.json").read_text())["metrics"]
    # the ego-motion baseline is exact on static points and errs on moving ones by their own motion
    assert ego["epe_static"] < 1e-4 and ego["static_offset"] < 1e-4 and ego["count_moving"] >= 0
    cfg = resolve_config(preset="lidar-flow-quick", overrides=[*LIDAR_TINY, "num_frames=2", f"data.cache={cache}"])
    ds = build_dataset(cfg["data"], "test", 2)
    own = torch.cat([(s["flow"] - s["ego_flow"])[s["mask"]].double().norm(dim=-1) for s in (ds[i] for i in range(len(ds)))])
    assert ego["epe"] == pytest.approx(own.mean().item(), rel=1e-6, abs=1e-7)
    assert zero["epe"] > ego["epe"]  # the ego moves 5-15 m/s: zero flow is far worse
    # the mean-flow baseline: the training split's mean flow vector, predicted everywhere
    mean = json.loads((quick / "flow" / "mean_flow" / "results.json").read_text())["metrics"]
    train = build_dataset(cfg["data"], "train", 2)
    want = torch.cat([s["flow"][s["mask"]].double() for s in (train[i] for i in range(len(train)))]).mean(0)
    np.testing.assert_allclose(mean["mean_flow"], want.numpy(), rtol=1e-5, atol=1e-6)
    err = torch.cat([(s["flow"][s["mask"]].double() - want).norm(dim=-1) for s in (ds[i] for i in range(len(ds)))])
    assert mean["epe"] == pytest.approx(err.mean().item(), rel=1e-5)
    assert want[0] < -0.3  # the ego drives +x at 5-15 m/s: static points flow back by 0.5-1.5 m
    table = (quick / "flow_table.md").read_text()
    assert "EPE moving m" in table and "static offset m" in table and "--data lidar" in table
    assert [line.split(" | ")[0] for line in table.splitlines() if line.startswith("| ") and "_" in line.split(" | ")[0]] \
        == ["| zero_flow", "| mean_flow", "| ego_flow", "| meteornet_chained_3f", "| meteornet_chained_3f_icpflows"]
    # the chained network scored again with ICP's backward flows: as `meteornet eval --backward-flow icp` says
    icp_row = json.loads((quick / "flow" / "meteornet_chained_3f_icpflows" / "results.json").read_text())["metrics"]
    best = quick / "flow" / "meteornet_chained_3f" / "best.pt"
    assert main(["eval", "--checkpoint", str(best), "--backward-flow", "icp", "--output", str(tmp_path / "icp.json")]) == 0
    assert icp_row["epe"] == pytest.approx(json.loads((tmp_path / "icp.json").read_text())["metrics"]["epe"], rel=1e-6)
    assert main([*argv[:-5], "meteornet_chained_4f_icpflows"]) == 1  # its network is not trained yet
    assert "scores the finished run" in capsys.readouterr().err
    # a second call (another run) reads the cache: nothing generated again
    assert main([*argv[:-5], "flownet3d_2f"]) == 0
    assert sorted(p.name for p in cache.rglob("*.npz")) == files
    # chained grouping trained and scored on ICP's backward flows: estimated once per item, beside the items
    assert main([*argv[:-5], "meteornet_chained_3f_icptrained"]) == 0
    run = quick / "flow" / "meteornet_chained_3f_icptrained"
    assert yaml.safe_load((run / "config.yaml").read_text())["data"]["backward_flow"] == "icp"
    assert len(list(cache.glob("rigidbackwardflows-*/*.npz"))) == 5
    assert "| meteornet_chained_3f_icptrained | 3 |" in (quick / "flow_table.md").read_text()
    with pytest.raises(SystemExit):
        main(["reproduce", "synthetic", "--data", "lidar", "--task", "action", "--out", str(out)])
    assert "no action sequences" in capsys.readouterr().err


@pytest.mark.slow
def test_lidar_seg_grid_names_the_lidar_classes(tmp_path):
    pytest.importorskip("trimesh")
    from meteornet.data.generated.lidar_seq import CLASSES

    out = tmp_path / "lidar"
    assert main(["reproduce", "synthetic", "--data", "lidar", "--task", "seg", "--jobs", "1", "--out", str(out),
                 *LIDAR_TINY, "data.params.num_frames=2", "--runs", "meteornet_chained_2f"]) == 0
    table = (out / "quick" / "seg_table.md").read_text()
    assert "| run | frames | params | mIoU % | mAcc % | " + " | ".join(CLASSES) + " |" in table
    assert "| meteornet_chained_2f | 2 |" in table and "--data lidar" in table


def test_table_lists_what_a_concurrent_call_finished_during_the_training(tmp_path, monkeypatch):
    import meteornet.reproduce.synthetic as syn

    out = tmp_path / "syn"
    flow = out / "quick" / "flow"
    real = syn._run

    def run_and_another_lane_finishes(task, label, *a):
        res = real(task, label, *a)
        for other in ("flownet3d_2f_seed10", "flownet3d_2f_seed9", "meteornet_direct_3f"):  # written meanwhile
            (flow / other).mkdir(parents=True)
            (flow / other / "results.json").write_text(json.dumps({**res, "run": str(flow / other)}))
        return res

    monkeypatch.setattr(syn, "_run", run_and_another_lane_finishes)
    assert main(["reproduce", "synthetic", "--task", "flow", "--runs", "zero_flow", "--out", str(out), *TINY]) == 0
    rows = [r["run"] for r in csv.DictReader(open(out / "quick" / "flow_results.csv"))]
    assert rows == ["zero_flow", "flownet3d_2f_seed9", "flownet3d_2f_seed10", "meteornet_direct_3f"]  # seeds in order
    # a run asked for with one seed keeps its other finished seeds in the table
    monkeypatch.setattr(syn, "_run", real)
    (flow / "zero_flow_seed1").mkdir()
    (flow / "zero_flow_seed1" / "results.json").write_text((flow / "zero_flow" / "results.json").read_text())
    assert main(["reproduce", "synthetic", "--task", "flow", "--runs", "zero_flow", "--out", str(out), *TINY]) == 0
    rows = [r["run"] for r in csv.DictReader(open(out / "quick" / "flow_results.csv"))]
    assert rows[:2] == ["zero_flow", "zero_flow_seed1"]


@pytest.mark.slow
def test_lanes_train_the_same_runs_as_one_after_another(tmp_path, capsys):
    runs = ["--task", "flow", *TINY, "--runs", "zero_flow", "flownet3d_2f", "--seeds", "0", "1"]
    assert main(["reproduce", "synthetic", "--out", str(tmp_path / "one"), *runs]) == 0
    capsys.readouterr()
    assert main(["reproduce", "synthetic", "--out", str(tmp_path / "two"), "--lanes", "2", *runs]) == 0
    said = capsys.readouterr().out
    from meteornet.reproduce.lanes import lane_threads

    assert "== flownet3d_2f_seed1: started" in said and f"2 lanes, {lane_threads(2)} thread(s) each" in said
    for name in ("zero_flow", "flownet3d_2f_seed0", "flownet3d_2f_seed1"):
        a, b = (json.loads((tmp_path / d / "quick" / "flow" / name / "results.json").read_text())["metrics"]
                for d in ("one", "two"))
        assert b["epe"] == pytest.approx(a["epe"], rel=1e-5)  # the same training, in a process of its own
        assert (tmp_path / "two" / "quick" / "flow" / "logs" / f"{name}.log").exists()
    rows = [r["run"] for r in csv.DictReader(open(tmp_path / "two" / "quick" / "flow_results.csv"))]
    assert rows == ["zero_flow", "flownet3d_2f_seed0", "flownet3d_2f_seed1"]
    # a finished grid starts nothing
    assert main(["reproduce", "synthetic", "--out", str(tmp_path / "two"), "--lanes", "2", *runs]) == 0
    assert "started" not in capsys.readouterr().out


@pytest.mark.slow
def test_a_failed_lane_is_named_with_its_log_and_the_others_finish(tmp_path, capsys):
    out = tmp_path / "syn"
    argv = ["reproduce", "synthetic", "--task", "flow", "--out", str(out), "--lanes", "2", *TINY, "model.width=-1",
            "--runs", "zero_flow", "flownet3d_2f"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "1 run(s) of the flow grid failed: flownet3d_2f" in err and str(out / "quick" / "flow" / "logs") in err
    assert "width must be > 0" in (out / "quick" / "flow" / "logs" / "flownet3d_2f.log").read_text()
    assert (out / "quick" / "flow" / "zero_flow" / "results.json").exists()
    assert not (out / "quick" / "flow" / "flownet3d_2f" / "results.json").exists()


def test_lanes_score_icp_flows_after_their_network_and_refuse_bad_counts(tmp_path, capsys):
    from meteornet.reproduce.lanes import Lane, train_in_lanes
    from meteornet.reproduce.synthetic import _lanes

    chosen = [("meteornet_chained_3f", [], [0, 1]), ("meteornet_chained_3f_icpflows", [], [0, 1]), ("zero_flow", [], [None])]
    (tmp_path / "meteornet_chained_3f_seed1").mkdir()
    (tmp_path / "meteornet_chained_3f_seed1" / "results.json").write_text("{}")  # finished: nothing waits for it
    lanes = {j.name: j for j in _lanes(chosen, tmp_path, ["--task", "flow"], ["x=1"])}
    assert sorted(lanes) == ["meteornet_chained_3f_icpflows_seed0", "meteornet_chained_3f_icpflows_seed1",
                             "meteornet_chained_3f_seed0", "zero_flow"]
    assert lanes["meteornet_chained_3f_icpflows_seed0"].after == "meteornet_chained_3f_seed0"
    assert lanes["meteornet_chained_3f_icpflows_seed1"].after is None
    assert lanes["meteornet_chained_3f_seed0"].args == ["--task", "flow", "x=1", "--runs", "meteornet_chained_3f",
                                                        "--seeds", "0"]
    assert lanes["zero_flow"].args == ["--task", "flow", "x=1", "--runs", "zero_flow"]
    with pytest.raises(ValueError, match="lanes must be >= 1"):
        train_in_lanes([], 0, tmp_path)
    with pytest.raises(ValueError, match="wait for runs that are not in the list: b"):
        train_in_lanes([Lane("a", [], "b")], 2, tmp_path)
    with pytest.raises(SystemExit):
        main(["reproduce", "synthetic", "--task", "flow", "--lanes", "0", "--out", str(tmp_path / "x")])
    assert "--jobs and --lanes must be >= 1, got" in capsys.readouterr().err


def test_ci_size_picks_the_ci_preset_where_there_is_one():
    from meteornet.reproduce.synthetic import grid_preset

    assert grid_preset("flow", "lidar", "ci") == "lidar-flow-ci"
    assert grid_preset("seg", "lidar", "ci") == "lidar-seg-quick"  # the quick one fits
    assert grid_preset("flow", "synthetic", "ci") == "flow-synthetic-quick"
    assert grid_preset("flow", "lidar", "full") == "lidar-flow" and grid_preset("seg", "synthetic") == "seg-synthetic-quick"
    with pytest.raises(ValueError, match="size must be quick, full or ci"):
        grid_preset("flow", "lidar", "tiny")


def test_the_successors_rows_start_from_their_own_presets_with_the_same_budget(tmp_path, capsys):
    from meteornet.config import list_presets
    from meteornet.reproduce.synthetic import grid, grid_preset, row_preset

    rows = dict(grid("action"))
    base = resolve_config(preset=grid_preset("action"))
    for label, model in (("pstnet_4f", "pstnet_cls"), ("p4transformer_4f", "p4transformer_cls"),
                         ("psttransformer_4f", "psttransformer_cls")):
        preset, rest = row_preset(grid_preset("action"), rows[label])
        assert preset == f"action-synthetic-quick-{label.split('_')[0]}" and preset in list_presets() and rest == []
        cfg = resolve_config(preset=preset)
        assert cfg["model"]["name"] == model
        # equal budget: the same data, frames, epochs and batch as MeteorNet's row
        assert cfg["data"] == base["data"] and cfg["num_frames"] == 4
        assert (cfg["train"]["epochs"], cfg["train"]["batch_size"]) == (base["train"]["epochs"], base["train"]["batch_size"])
    assert row_preset("x", ["num_frames=4"]) == ("x", ["num_frames=4"])
    # the longer grid has no successor presets: those rows are left out, and asking for one is refused
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "synthetic", "--task", "action", "--full", "--runs", "pstnet_4f", "--out", str(tmp_path)])
    assert e.value.code == 2
    said = capsys.readouterr()
    assert "leaves out pstnet_4f, p4transformer_4f, psttransformer_4f: no preset action-synthetic-pstnet" in said.out
    assert "--runs pstnet_4f: not in the full grid" in said.err
