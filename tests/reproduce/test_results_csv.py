import csv
import io
import math

import pytest

from meteornet.reproduce.results_csv import join, read_results_csv, results_csv

FLOW = ["zero_flow", "flownet3d_2f", "meteornet_direct_3f"]


def _flow(epe: float, **more) -> dict:
    m = {"epe": epe, "epe_std": 0.1, "acc_strict": 0.2, "acc_relaxed": 0.3, "outlier@0.3": 0.4, "outlier_1m": 0.05,
         "count": 100, **more}
    return {"run": "", "parameters": 79475, "train_seconds": 12.5, "seconds_per_epoch": 2.5, "metrics": m}


def _write(tmp_path, rows, name="r.csv", preset="flow-synthetic-quick"):
    p = tmp_path / name
    p.write_text(results_csv(rows, lambda label: "2", lambda r: 2.25, preset))
    return p


def test_rows_read_back_equal_what_was_written(tmp_path):
    rows = [("zero_flow", _flow(1.0697014505710332)), ("flownet3d_2f_seed1", _flow(0.1 + 0.2, epe_moving=0.5))]
    back = read_results_csv(_write(tmp_path, rows), "flow", "flow-synthetic-quick", FLOW)
    assert [n for n, _ in back] == ["zero_flow", "flownet3d_2f_seed1"]
    for (_, a), (_, b) in zip(rows, back):
        assert b["metrics"] == {k: float(v) for k, v in a["metrics"].items()}  # repr: every bit kept
        assert b["parameters"] == 79475 and isinstance(b["parameters"], int)
        assert b["train_seconds"] == 12.5 and b["median_seconds_per_epoch"] == 2.25
    assert "epe_moving" not in back[0][1]["metrics"]  # an empty cell is no metric


def test_per_class_lists_get_a_column_each(tmp_path):
    seg = {"run": "", "parameters": 9, "train_seconds": 1.0, "seconds_per_epoch": 1.0,
           "metrics": {"miou": 0.5, "macc": 0.6, "iou": [0.25, 0.75, math.nan], "acc": [1.0, 0.0, 0.5]}}
    p = _write(tmp_path, [("pointnet2_1f_seed0", seg)], preset="lidar-seg-quick")
    head = next(csv.reader(io.StringIO(p.read_text())))
    assert [c for c in head if c.startswith("metric_iou")] == ["metric_iou[0]", "metric_iou[1]", "metric_iou[2]"]
    (_, back), = read_results_csv(p, "seg", "lidar-seg-quick", ["pointnet2_1f"])
    assert back["metrics"]["iou"][:2] == [0.25, 0.75] and math.isnan(back["metrics"]["iou"][2])
    assert back["metrics"]["acc"] == [1.0, 0.0, 0.5]


def test_join_keeps_this_folders_rows_and_the_grid_order(tmp_path):
    here = [("zero_flow", _flow(1.0)), ("meteornet_direct_3f_seed1", _flow(0.2))]
    a = read_results_csv(_write(tmp_path, [("meteornet_direct_3f_seed1", _flow(0.9)), ("meteornet_direct_3f_seed0",
                                           _flow(0.3)), ("flownet3d_2f_seed2", _flow(0.5))]), "flow", "", FLOW)
    rows = join(here, a, FLOW)
    assert [n for n, _ in rows] == ["zero_flow", "flownet3d_2f_seed2", "meteornet_direct_3f_seed0",
                                    "meteornet_direct_3f_seed1"]
    assert rows[3][1]["metrics"]["epe"] == 0.2  # the run finished here, not the CSV's
    b = read_results_csv(_write(tmp_path, [("flownet3d_2f_seed2", _flow(0.5))], "b.csv"), "flow", "", FLOW)
    with pytest.raises(ValueError, match=r"flownet3d_2f_seed2 is in both .*r\.csv and .*b\.csv"):
        join(here, [*a, *b], FLOW)


def test_bad_files_are_refused_by_name(tmp_path):
    good = _write(tmp_path, [("flownet3d_2f_seed0", _flow(0.3))])
    with pytest.raises(ValueError, match=r"no such file"):
        read_results_csv(tmp_path / "none.csv", "flow", "", FLOW)
    with pytest.raises(ValueError, match=r"of preset flow-synthetic-quick, this grid's is lidar-flow-quick"):
        read_results_csv(good, "flow", "lidar-flow-quick", FLOW)
    with pytest.raises(ValueError, match=r"'flownet3d_2f_seed0' is no run of the flow grid"):
        read_results_csv(good, "flow", "", ["zero_flow"])
    with pytest.raises(ValueError, match=r"not a results CSV of the seg grid \(no column metric_miou, metric_macc\)"):
        read_results_csv(good, "seg", "", ["pointnet2_1f"])
    head, line = good.read_text().splitlines()
    (tmp_path / "bad.csv").write_text(head + "\n" + line.replace(",0.3,", ",n/a,", 1) + "\n")
    with pytest.raises(ValueError, match=r"bad\.csv, line 2 \(flownet3d_2f_seed0\): could not convert"):
        read_results_csv(tmp_path / "bad.csv", "flow", "", FLOW)
    # a CSV written before the preset column existed is taken as this grid's
    old = "\n".join(",".join(c for i, c in enumerate(line.split(",")) if i != 5 and c != "preset"
                             and c != "flow-synthetic-quick") for line in good.read_text().splitlines())
    (tmp_path / "old.csv").write_text(old)
    (name, r), = read_results_csv(tmp_path / "old.csv", "flow", "lidar-flow-quick", FLOW)
    assert name == "flownet3d_2f_seed0" and r["metrics"]["epe"] == 0.3
