"""Statistics of LiDAR sweeps (the realism comparison) against counts made by hand."""

import numpy as np
import pytest

from meteornet.data.generated.lidar_sim.stats import (
    MOVING_THRESHOLD,
    RANGE_BINS,
    sweep_statistics,
)


def test_statistics_equal_brute_force_counts():
    g = np.random.default_rng(0)
    n = 5000
    p = g.normal(0, 15, (n, 3))
    origin = np.array([1.0, -2.0, 1.5])
    ring = g.integers(0, 30, n)  # rings 30, 31 empty of 32
    ground = g.random(n) < 0.3
    ego = g.normal(0, 0.5, (n, 3))
    obj = np.zeros((n, 3))
    mov = g.random(n) < 0.1
    obj[mov] = g.normal(0, 1, (mov.sum(), 3))
    obj[mov] *= np.maximum(1.0, MOVING_THRESHOLD / np.linalg.norm(obj[mov], axis=1))[:, None] * 1.01
    st = sweep_statistics(p, ring=ring, num_rings=32, origin=origin, flow=ego + obj, ego_flow=ego, ground=ground)
    r = np.sqrt(((p - origin) ** 2).sum(1))
    assert st["points"] == n
    assert st["range p50 m"] == pytest.approx(np.sort(r)[n // 2], rel=1e-3)
    shares = [st[k] for k in st if k.startswith("range ") and k.endswith(" m %")]
    assert len(shares) == len(RANGE_BINS) - 1 and sum(shares) == pytest.approx(100.0)
    assert st["range 10-20 m %"] == pytest.approx(100.0 * sum(10 <= x < 20 for x in r) / n)
    counts = [int((ring == k).sum()) for k in range(32)]
    assert st["rings with points"] == 30
    assert st["points per ring p50"] == pytest.approx(np.median(counts))
    assert st["points per ring p10"] == pytest.approx(np.percentile(counts, 10))
    assert st["ground %"] == pytest.approx(100.0 * ground.mean())
    assert st["moving %"] == pytest.approx(100.0 * mov.mean())  # found from flow - ego_flow
    assert st["object flow p50 m"] == pytest.approx(np.median(np.linalg.norm(obj[mov], axis=1)), rel=1e-9)
    assert st["flow p90 m"] == pytest.approx(np.percentile(np.linalg.norm(ego + obj, axis=1), 90))
    # a given moving mask wins; without rings, flows or masks the entries are NaN, not zeros
    assert sweep_statistics(p, moving=np.arange(n) < n // 4)["moving %"] == pytest.approx(25.0)
    bare = sweep_statistics(p)
    assert all(np.isnan(bare[k]) for k in ("rings with points", "points per ring p50", "ground %", "moving %",
                                            "flow p50 m", "object flow p90 m"))


def test_statistics_name_bad_input():
    p = np.zeros((10, 3))
    p[:, 0] = 5
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\) with N >= 1, got \(10, 2\)"):
        sweep_statistics(p[:, :2])
    with pytest.raises(ValueError, match="ring has 9 entries for 10 points"):
        sweep_statistics(p, ring=np.zeros(9, int))
    with pytest.raises(ValueError, match=r"ring indices must be in \[0, 4\), got 0 to 4"):
        sweep_statistics(p, ring=np.arange(10) % 5, num_rings=4)
    with pytest.raises(ValueError, match=r"ego_flow must have shape \(10, 3\)"):
        sweep_statistics(p, flow=p, ego_flow=p[:5])


def test_the_decoded_ouster_scan_lies_on_its_metadata_rings():
    from pathlib import Path

    z = np.load(Path(__file__).parents[1] / "data/real/ouster_os1_128_pcap/first_scan_decoded.npz")
    xyz, ring = z["xyz_0"].astype(np.float64), z["ring_0"]
    assert len(xyz) == 107647 and int(z["rows"]) == 128 and int(z["columns"]) == 1024  # 82.1 % of its pixels
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    far = np.linalg.norm(xyz, axis=1) > 5  # the beam origins' offsets from the sensor centre matter less there
    med = np.array([np.median(el[(ring == k) & far]) for k in range(128)])
    assert np.all(np.diff(med) < 0)  # ring 0 highest
    assert np.abs(med - z["beam_altitude_angles"]).max() < 0.5


@pytest.mark.slow
def test_the_realism_comparison_runs_on_the_test_recordings(tmp_path, capsys):
    pytest.importorskip("trimesh")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "lidar_realism.py"
    spec = importlib.util.spec_from_file_location("lidar_realism", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--seeds", "0", "--out", str(tmp_path / "r.md"), "--pictures", str(tmp_path)]) == 0
    text = (tmp_path / "r.md").read_text()
    av2_row = next(line for line in text.splitlines() if line.startswith("| points |"))
    assert "| 24,808 |" in av2_row  # the test copy of the Argoverse 2 sweep: every 4th point
    assert "| 107,647 |" in text  # the Ouster scan's returns
    assert (tmp_path / "lidar-realism-av2.png").stat().st_size > 0 and (tmp_path / "lidar-realism-ouster.png").exists()
