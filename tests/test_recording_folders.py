"""Folders of frames as users have them: an Open3D-ML folder (points beside labels), a KITTI
folder with a frame deleted, files named by their timestamps, options that do not apply, and the
hints of `predict` given a folder or the wrong number of files. The real Ouster frames
(tests/data/real) where they show it."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from meteornet.sources import FolderSource, open_source

from .cli_helpers import run_cli as cli
from .engine.helpers import untrained_checkpoint

OUSTER = Path(__file__).resolve().parent / "data" / "real" / "ouster_os0_10scans"


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return untrained_checkpoint(tmp_path_factory.mktemp("folders"))


def _open3d_ml(root: Path, n=3) -> Path:
    g = np.random.default_rng(0)
    root.mkdir()
    for i in range(n):
        np.save(root / f"points_{i:04d}.npy", g.uniform(-5, 5, (200, 3)).astype(np.float32))
        np.save(root / f"labels_{i:04d}.npy", g.integers(0, 4, 200))
    return root


def test_a_folder_of_points_beside_labels_names_the_pattern_and_glob_picks_the_frames(tmp_path, ckpt):
    root = _open3d_ml(tmp_path / "o3d")
    with pytest.raises(ValueError, match=r"holds point files of 2 name patterns \(labels_\*\.npy: 3, points_\*\.npy: 3\): "
                                         r"pick the frames with pattern= 'points_\*\.npy'"):
        FolderSource(root)
    frames = list(FolderSource(root, pattern="points_*.npy"))
    assert len(frames) == 3 and frames[0].points.shape == (200, 3)
    path, _ = ckpt
    r = cli("predict", "--stream", "--checkpoint", path, "--input", root, "--output", tmp_path / "p.npz")
    assert r.returncode == 1 and "pick the frames with --glob 'points_*.npy'" in r.stderr
    r = cli("predict", "--stream", "--checkpoint", path, "--input", root, "--output", tmp_path / "p.npz", "--glob",
            "points_*.npy")
    assert r.returncode == 0, r.stderr
    assert "1 window ->" in r.stdout
    r = cli("predict", "--stream", "--checkpoint", path, "--input", root, "--output", tmp_path / "p.npz", "--glob", "x_*")
    assert r.returncode == 1 and "matching --glob 'x_*'" in r.stderr


def test_a_kitti_folder_with_a_frame_deleted_matches_times_by_frame_number(tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(OUSTER / "velodyne", seq / "velodyne")
    shutil.copy(OUSTER / "times.txt", seq / "times.txt")
    (seq / "velodyne" / "000004.bin").unlink()
    times = np.loadtxt(seq / "times.txt")
    src = FolderSource(seq / "velodyne")
    assert len(src) == 9 and src.time_source.endswith("times.txt (line = frame number)")
    got = [f.timestamp for f in src]
    np.testing.assert_allclose(got, np.delete(times, 4))
    # names that are not frame numbers cannot be matched: said
    (seq / "velodyne" / "000003.bin").rename(seq / "velodyne" / "scan_b.bin")
    with pytest.raises(ValueError, match="has 10 timestamps for the 9 frames .* the file names are not frame numbers"):
        FolderSource(seq / "velodyne")


def test_timestamps_from_file_names(tmp_path):
    pts = np.random.default_rng(0).uniform(-5, 5, (50, 4)).astype(np.float32)
    pts[:, 3] = np.abs(pts[:, 3]) / 5  # reflectance 0..1
    for name, unit, stamps in (("ns", 1e-9, [1557858039302414000, 1557858039402414000]),
                               ("us", 1e-6, [1557858039302414, 1557858039402414])):
        d = tmp_path / name
        d.mkdir()
        for s in stamps:
            pts.tofile(d / f"{s}.bin")
        src = FolderSource(d)
        assert src.time_source == f"file names ({name})"
        np.testing.assert_allclose([f.timestamp for f in src], [s * unit for s in stamps])
    raw = tmp_path / "kitti_raw"  # KITTI raw's 10-digit frame numbers are no timestamps
    raw.mkdir()
    for i in range(2):
        pts.tofile(raw / f"{i:010d}.bin")
    assert FolderSource(raw).time_source is None and [f.timestamp for f in FolderSource(raw)] == [None, None]


def test_options_that_do_not_apply_are_refused_by_their_name(tmp_path):
    pcd = tmp_path / "pcd"
    pcd.mkdir()
    (pcd / "a.pcd").write_text("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n"
                               "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n1 2 3\n")
    with pytest.raises(ValueError, match="layout= applies to .bin frames; .* holds .pcd files"):
        open_source(pcd, layout="nuscenes")
    r = cli("show", "--input", pcd, "--output", tmp_path / "x.png", "--bin-fields", "nuscenes")
    assert r.returncode == 1 and "--bin-fields applies to .bin frames" in r.stderr
    with pytest.raises(ValueError, match="pattern= applies to folders of point files"):
        open_source(pcd / "a.pcd", pattern="*.pcd")


def test_predict_names_stream_for_a_folder_and_for_too_many_files(tmp_path, ckpt):
    path, frames = ckpt
    r = cli("predict", "--checkpoint", path, "--input", OUSTER / "velodyne", "--output", tmp_path / "p.npz")
    assert r.returncode == 1 and "is a folder: predict reads one point file per frame" in r.stderr
    assert "add --stream" in r.stderr
    r = cli("predict", "--checkpoint", path, "--input", *frames, frames[0], "--output", tmp_path / "p.npz")
    assert r.returncode == 1 and "trained on 3 frame(s); got 4 frame(s) from 4 file(s): give 3 (oldest first)" in r.stderr
    assert "window by window with --stream" in r.stderr
    r = cli("predict", "--stream", "--checkpoint", path, "--input", OUSTER / "velodyne", "--output", tmp_path / "s.npz")
    assert r.returncode == 0, r.stderr
    assert "timestamps from" in r.stderr and "times.txt" in r.stderr
    with np.load(tmp_path / "s.npz") as z:
        assert str(z["time_source"]).endswith("times.txt")


def test_robosense_pcds_give_their_time_stamp_field(tmp_path):
    """A RoboSense PCD holds x, y, z, intensity and a per-point time_stamp (absolute seconds):
    the frame's time is its median; a field of offsets within the scan is no frame time."""
    pypcd4 = pytest.importorskip("pypcd4")
    g = np.random.default_rng(0)
    d = tmp_path / "rs"
    d.mkdir()
    for i, t0 in enumerate((1663055740.10, 1663055740.20)):
        xyz = g.uniform(-30, 30, (300, 3)).astype(np.float32)
        stamp = t0 + np.linspace(0, 0.099, 300)
        pc = pypcd4.PointCloud.from_points([xyz[:, 0], xyz[:, 1], xyz[:, 2], g.uniform(0, 255, 300).astype(np.float32),
                                            stamp], ("x", "y", "z", "intensity", "time_stamp"),
                                           (np.float32, np.float32, np.float32, np.float32, np.float64))
        pc.save(d / f"scan_{i:03d}.pcd")
    src = FolderSource(d)
    got = [f.timestamp for f in src]
    np.testing.assert_allclose(got, [1663055740.10 + 0.0495, 1663055740.20 + 0.0495], atol=1e-6)
    assert src.time_source == "the PCDs' per-point time field (median)"


def test_too_few_points_names_the_smallest_number_that_works(tmp_path, ckpt):
    path, frames = ckpt
    r = cli("predict", "--checkpoint", path, "--input", *frames, "--output", tmp_path / "p.npz", "--num-points", "10")
    assert r.returncode == 1 and "allow_repeat" not in r.stderr
    # its first level samples 32 points from the 3 frames together: 11 per frame is the least
    assert "--num-points 10: the network samples more points per frame than that; give --num-points 11 or more" in r.stderr
    assert cli("predict", "--checkpoint", path, "--input", *frames, "--output", tmp_path / "p.npz",
               "--num-points", "11").returncode == 0
