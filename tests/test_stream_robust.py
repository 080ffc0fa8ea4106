"""One bad frame never costs the stream: a frame that cannot be read or holds no valid point is
skipped with a warning (the window starts again after it), --strict stops at it; the output is
written as the windows are done (a folder of per-window files, .ply with class colours), and
Ctrl-C keeps what was finished. Range images (H, W, C) read one way in every verb. On the real
Ouster frames of tests/data/real."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from .cli_helpers import run_cli as cli
from .engine.helpers import untrained_checkpoint

OUSTER = Path(__file__).resolve().parent / "data" / "real" / "ouster_os0_10scans"


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return untrained_checkpoint(tmp_path_factory.mktemp("robust"))


def _damaged(tmp_path) -> Path:
    """The Ouster sequence with frame 4 an empty file and frame 7 all NaN."""
    seq = tmp_path / "seq"
    shutil.copytree(OUSTER / "velodyne", seq / "velodyne")
    shutil.copy(OUSTER / "times.txt", seq / "times.txt")
    (seq / "velodyne" / "000004.bin").write_bytes(b"")
    np.full((500, 4), np.nan, np.float32).tofile(seq / "velodyne" / "000007.bin")
    return seq / "velodyne"


def test_bad_frames_are_skipped_with_a_warning_and_the_window_starts_again(tmp_path, ckpt):
    path, _ = ckpt
    seq = _damaged(tmp_path)
    r = cli("predict", "--stream", "--checkpoint", path, "--input", seq, "--output", tmp_path / "s.npz")
    assert r.returncode == 0, r.stderr
    assert "warning: frame 4 skipped: the frame holds no points; the window starts again after it" in r.stderr
    assert "warning: frame 7 skipped: all 500 points are invalid (NaN, inf or at the origin)" in r.stderr
    assert "2 bad frame(s) skipped (4, 7;" in r.stderr and "values are not points" not in r.stderr
    with np.load(tmp_path / "s.npz") as z:
        # 3-frame windows: 0-2, 1-3; after 4: 5-6 then 7 breaks it; 8-9 are two frames
        assert z["frames"].tolist() == [2, 3] and z["skipped_frames"].tolist() == [4, 7] and bool(z["complete"])
    r = cli("predict", "--stream", "--checkpoint", path, "--input", seq, "--output", tmp_path / "t.npz", "--strict")
    assert r.returncode == 1 and "frame 4: the frame holds no points" in r.stderr
    assert not (tmp_path / "t.npz").exists()


def test_a_folder_output_gets_a_file_per_window_and_ply_frames_have_class_colours(tmp_path, ckpt):
    path, _ = ckpt
    out = tmp_path / "windows"
    r = cli("predict", "--stream", "--checkpoint", path, "--input", OUSTER / "velodyne", "--output", out,
            "--frame-format", "ply")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == [f"{i:06d}.ply" for i in range(2, 10)] + ["index.npz"]
    ply = (out / "000005.ply").read_bytes()
    head = ply[:ply.index(b"end_header")].decode()
    assert "property int label" in head and "property uchar red" in head and "comment class 0 " in head
    with np.load(out / "index.npz") as z:
        assert z["frames"].tolist() == list(range(2, 10)) and str(z["time_source"]).endswith("times.txt")
    r = cli("predict", "--stream", "--checkpoint", path, "--input", OUSTER / "velodyne", "--output", out)
    assert r.returncode == 1 and "holds files already: give a new or empty folder" in r.stderr
    r = cli("predict", "--stream", "--checkpoint", path, "--input", OUSTER / "velodyne", "--output", tmp_path / "a.npz",
            "--frame-format", "ply")
    assert r.returncode == 1 and "per-window files go into a folder" in r.stderr


def test_ctrl_c_keeps_the_windows_finished(tmp_path, ckpt, monkeypatch):
    from meteornet.stream import predict as sp

    real = sp._quietly

    def interrupted(src, limit):
        for fr in real(src, limit):
            if fr.index == 6:
                raise KeyboardInterrupt
            yield fr

    monkeypatch.setattr(sp, "_quietly", interrupted)
    path, _ = ckpt
    with pytest.raises(sp.StreamInterrupted, match=r"the 4 window\(s\) finished are written to .*s\.npz \(complete = False\)"):
        sp.predict_stream(path, OUSTER / "velodyne", tmp_path / "s.npz")
    with np.load(tmp_path / "s.npz") as z:
        assert z["frames"].tolist() == [2, 3, 4, 5] and not bool(z["complete"]) and "labels_5" in z.files
    r = cli("predict", "--stream", "--checkpoint", path, "--input", OUSTER / "velodyne", "--output", tmp_path / "w")
    assert r.returncode == 130
    assert r.stderr.strip() == (f"meteornet predict: interrupted; the 4 window(s) finished are written to "
                                f"{tmp_path / 'w'} (complete = False)")
    assert sorted(p.name for p in (tmp_path / "w").iterdir()) == [f"{i:06d}.npz" for i in (2, 3, 4, 5)] + ["index.npz"]


def test_a_range_image_is_one_organised_frame_in_every_verb(tmp_path, ckpt):
    """SqueezeSeg's (64, 512, 6): x, y, z, intensity, range, label per pixel."""
    path, _ = ckpt
    g = np.random.default_rng(0)
    img = np.zeros((64, 512, 6), np.float32)
    img[..., :3] = g.uniform(-20, 20, (64, 512, 3))
    img[..., 3] = g.uniform(0, 1, (64, 512))
    np.save(tmp_path / "r.npy", img)
    r = cli("predict", "--checkpoint", path, "--input", *[tmp_path / "r.npy"] * 3, "--output", tmp_path / "p.npz")
    assert r.returncode == 0, r.stderr
    with np.load(tmp_path / "p.npz") as z:
        assert z["labels"].shape == (64 * 512,)
        np.testing.assert_array_equal(z["points_0"], img[..., :3].reshape(-1, 3))
    r = cli("predict", "--checkpoint", path, "--input", tmp_path / "r.npy", "--output", tmp_path / "q.npz")
    assert r.returncode == 1
    assert "r.npy is read as one organised frame (H, W, C): a whole sequence (T, N, C) needs --sequence" in r.stderr
    np.save(tmp_path / "s.npy", img[:3])  # (3, 512, 6): three frames only when asked
    r = cli("predict", "--checkpoint", path, "--input", tmp_path / "s.npy", "--output", tmp_path / "q.npz", "--sequence")
    assert r.returncode == 0, r.stderr
    (tmp_path / "frames").mkdir()
    for i in range(3):
        np.save(tmp_path / "frames" / f"{i:06d}.npy", img)
    r = cli("predict", "--stream", "--checkpoint", path, "--input", tmp_path / "frames", "--output", tmp_path / "t.npz")
    assert r.returncode == 0, r.stderr
    with np.load(tmp_path / "t.npz") as z:
        assert z["labels_2"].shape == (64 * 512,)


def test_a_frame_gap_is_one_warning_line_not_a_python_warning(tmp_path, ckpt):
    path, _ = ckpt
    seq = tmp_path / "seq"
    shutil.copytree(OUSTER / "velodyne", seq / "velodyne")
    t = np.loadtxt(OUSTER / "times.txt")
    t[6:] += 0.2  # frame 6 comes 0.3 s after frame 5, the others 0.1 s apart
    np.savetxt(seq / "times.txt", t)
    r = cli("predict", "--stream", "--checkpoint", path, "--input", seq / "velodyne", "--output", tmp_path / "s.npz")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "comes" in ln]
    assert len(lines) == 1 and lines[0].startswith("meteornet predict: warning: frame 6 comes 0.300 s after the previous")
    assert "UserWarning" not in r.stderr and "warnings.warn" not in r.stderr
