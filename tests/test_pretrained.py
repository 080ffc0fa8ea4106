"""The networks shipped inside the package: ``meteornet pretrained``, ``pretrained:NAME`` in
place of a checkpoint, ``meteornet.pretrained.load``, and each network's documented figures on
the real files of tests/data/real measured again."""

import ast
import json
from fnmatch import fnmatch
from pathlib import Path

import pytest
import torch

from meteornet import pretrained
from meteornet.cli import main

ROOT = Path(__file__).resolve().parents[1]
AV2 = ROOT / "tests" / "data" / "real" / "av2_7fab2350"


def test_every_shipped_network_is_listed_small_and_packaged(capsys):
    assert pretrained.names() == ["flownet3d-lidar-ego-2f", "flownet3d-synthetic-2f", "meteornet-flow-lidar-ego-3f",
                                  "meteornet-seg-lidar-xyz-3f"]
    assert main(["pretrained"]) == 0
    out = capsys.readouterr().out
    for name in pretrained.names():
        m = pretrained.info(name)
        assert f"pretrained:{name}: {m['model']}, task {m['task']}, {m['frames']} frame(s)" in out
        assert m["command"] in out and f"preset {m['preset']}, seed {m['seed']}" in out and "real data, network:" in out
        assert m["task"] != "seg" or f"classes {', '.join(m['classes'])}" in out
        assert main(["pretrained", "--path", name]) == 0
        assert Path(capsys.readouterr().out.strip()) == pretrained.path(name)
    sizes = [pretrained.path(n).stat().st_size for n in pretrained.names()]
    assert max(sizes) <= 10 * 2**20 and sum(sizes) <= 30 * 2**20
    # the wheel carries them: pyproject's package data covers every shipped file and the table
    # (the package-data line itself: tomllib is Python >= 3.11, the package supports 3.10)
    line = next(ln for ln in (ROOT / "pyproject.toml").read_text().splitlines() if ln.startswith("meteornet = ["))
    data = ast.literal_eval(line.split("=", 1)[1].strip())
    for f in [*(pretrained.path(n) for n in pretrained.names()), pretrained.path(pretrained.names()[0]).parent / "manifest.json"]:
        rel = f.relative_to(ROOT / "src" / "meteornet").as_posix()
        assert any(fnmatch(rel, pat) for pat in data), rel
    assert main(["pretrained", "--path", "nope"]) == 1
    assert ("no shipped network 'nope'; shipped: flownet3d-lidar-ego-2f, flownet3d-synthetic-2f, "
            "meteornet-flow-lidar-ego-3f, meteornet-seg-lidar-xyz-3f") in capsys.readouterr().err


def test_load_and_the_pretrained_prefix_give_the_same_network():
    from meteornet.engine.run import load_run

    name = "flownet3d-synthetic-2f"
    run = pretrained.load(name)
    same = load_run(f"pretrained:{name}")
    assert run.rc.task == "flow" and run.rc.num_frames == 2 and same.path == pretrained.path(name)
    x = torch.rand(1, 2, 400, 3, generator=torch.Generator().manual_seed(0)) * 6 - 3
    with torch.no_grad():
        y = run.model(x)
        assert y.shape == (1, 400, 3) and torch.equal(y, same.model(x))
    with pytest.raises(ValueError, match="no shipped network 'x'"):
        load_run("pretrained:x")


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in pretrained.names() if pretrained.info(n).get("real")])
def test_the_documented_real_data_figures_hold(name, tmp_path, capsys):
    """``eval --labelled`` with ``pretrained:NAME`` on the real recording the table names: every
    figure it documents, to 0.01 m."""
    m = pretrained.info(name)
    real = m["real"]
    out = tmp_path / "m.json"
    args = real["command"].split()[1:]
    args[args.index("--labelled") + 1] = str(ROOT / args[args.index("--labelled") + 1])
    assert main([*args, "--output", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    for row, figs in real.items():
        if isinstance(figs, dict):
            for k, v in figs.items():
                assert rows[row][k] == pytest.approx(v, abs=0.01), (row, k, rows[row][k], v)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in pretrained.names() if pretrained.info(n).get("real_poses")])
def test_the_documented_figures_on_the_scans_with_poses_hold(name, tmp_path):
    """benchmarks/eval_ouster_poses.py's measurement of ``pretrained:NAME`` on the real OS-1-128
    scans and their poses, and its baselines: every figure the table documents, to 2 mm."""
    import importlib.util

    import numpy as np

    spec = importlib.util.spec_from_file_location("eval_ouster_poses", ROOT / "benchmarks" / "eval_ouster_poses.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    from meteornet.engine.ego import measure_ego

    scans, P = bench.load_scans()
    pts, flow = bench.run(f"pretrained:{name}", scans, tmp_path)
    got = {"network": bench.score(flow, bench.pose_flow(pts, P, 1, 2))["epe"]}
    p1 = scans[1].astype(np.float64)
    icp = measure_ego(scans[1], scans[2])
    got["ICP alone"] = bench.score(p1 @ icp[:3, :3].T + icp[:3, 3] - p1, bench.pose_flow(p1, P, 1, 2))["epe"]
    got["zero flow"] = bench.score(np.zeros_like(p1), bench.pose_flow(p1, P, 1, 2))["epe"]
    for row, figs in pretrained.info(name)["real_poses"].items():
        if isinstance(figs, dict):
            assert got[row] == pytest.approx(figs["epe"], abs=0.002), (row, got[row], figs["epe"])


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in pretrained.names() if pretrained.info(n).get("real_ground")])
def test_the_documented_ground_figures_on_the_real_scans_hold(name, tmp_path):
    """benchmarks/eval_seg_ground.py's measurement of the segmentation network ``pretrained:NAME`` on
    the real OS-1-128 scans (the ground plane each scan labels itself): every figure, to 0.01."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("eval_seg_ground", ROOT / "benchmarks" / "eval_seg_ground.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    got = bench.run(f"pretrained:{name}", tmp_path)
    for k, v in pretrained.info(name)["real_ground"]["network"].items():
        assert got[k] == pytest.approx(v, abs=0.01), (k, got[k], v)
