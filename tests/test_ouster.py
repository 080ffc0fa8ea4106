"""Ouster recordings through ouster-sdk (the [ouster] extra). ouster-sdk pins rosbags==0.9.23,
which the [test] extra excludes, so these tests skip in the main test environment and run in
an environment of their own (`.ci/run`: `pip install -e ".[ouster]" pytest`)."""

import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ouster.sdk")

from meteornet.sources import OusterSource, open_source  # noqa: E402

REAL = Path(__file__).resolve().parent / "data" / "real"
OSF = REAL / "ouster_os0_10scans" / "osf_fw_3.2_10scans.osf"
PCAP = REAL / "ouster_os1_128_pcap" / "OS-1-128_v2.3.0_1024x10_lb_n3_first_scan.pcap"


def test_osf_scans_equal_their_decoded_frames_and_times():
    src = open_source(OSF)
    assert isinstance(src, OusterSource)
    with pytest.warns(UserWarning, match=r"dropped 102,484 invalid points of 163,840 \(62.6 %"):
        frames = list(src)
    assert len(frames) == 10
    times = np.loadtxt(REAL / "ouster_os0_10scans" / "times.txt")
    for f in frames:
        ref = np.fromfile(REAL / "ouster_os0_10scans" / "velodyne" / f"{f.index:06d}.bin", "<f4").reshape(-1, 4)
        np.testing.assert_array_equal(f.points[::4], ref[:, :3])  # the folder holds every 4th point
        np.testing.assert_array_equal(f.intensity[::4], ref[:, 3])
        assert f.timestamp == pytest.approx(times[f.index], abs=1e-6)
    assert len(list(open_source(OSF, keep_invalid=True))[0].points) == 2048 * 8


def test_a_pcap_with_its_metadata(tmp_path):
    src = open_source(PCAP)  # the json beside it
    with pytest.warns(UserWarning, match=r"dropped 23,425 invalid points of 131,072 \(17.9 %"):
        (scan,) = list(src)
    assert scan.points.shape == (131072 - 23425, 3) and 0 <= scan.intensity.min() and scan.intensity.max() <= 255
    alone = tmp_path / "scan.pcap"
    shutil.copy(PCAP, alone)
    with pytest.raises(ValueError, match="a pcap needs its sensor metadata json: pass metadata="):
        open_source(alone)
    (same,) = list(open_source(alone, metadata=PCAP.with_suffix(".json")))
    np.testing.assert_array_equal(same.points, scan.points)


def test_predict_stream_on_the_osf(tmp_path, capsys):
    from meteornet.cli import main

    from .engine.helpers import tiny_run

    ckpt = tiny_run("seg", tmp_path / "run", "train.epochs=1", "data.params.num_points=300")
    capsys.readouterr()
    assert main(["predict", "--stream", "--checkpoint", str(ckpt), "--input", str(OSF), "--output", str(tmp_path / "o.npz")]) == 0
    cap = capsys.readouterr()
    assert "8 windows" in cap.out and cap.err.count("dropped 102,484 invalid points") == 1
    with np.load(tmp_path / "o.npz") as z:
        assert z["labels_9"].shape == z["points_9"].shape[:1] and str(z["time_source"]) == "recording"


def test_the_decoded_scan_of_the_realism_comparison_equals_the_pcap():
    with pytest.warns(UserWarning, match="dropped 23,425 invalid points"):
        (scan,) = list(open_source(PCAP))
    with np.load(REAL / "ouster_os1_128_pcap" / "first_scan_decoded.npz") as z:
        xyz, refl = z["xyz_0"].astype(np.float32), z["reflectivity_0"]
    assert xyz.shape == scan.points.shape
    np.testing.assert_allclose(xyz, scan.points, rtol=2.0**-11, atol=1e-3)  # float16: 11 bits of mantissa
    np.testing.assert_array_equal(refl.astype(np.float32), scan.intensity)
