"""The command line refuses careless inputs up front, by option name, before any work or
any write: folders where files are expected (and the converse), outputs that cannot be
written, options that cannot apply, counts out of range."""

import numpy as np
import pytest

from meteornet.cli import main

from .engine.helpers import untrained_checkpoint


@pytest.fixture
def ckpt(tmp_path):
    path, frames = untrained_checkpoint(tmp_path)
    return path, [str(f) for f in frames]


def _err(capsys):
    return capsys.readouterr().err


def test_eval_output_folder_and_data_root_are_refused_before_evaluating(tmp_path, ckpt, capsys):
    path, _ = ckpt
    assert main(["eval", "--checkpoint", str(path), "--output", str(tmp_path)]) == 1
    assert f"--output {tmp_path} is a folder" in _err(capsys)
    assert main(["eval", "--checkpoint", str(path), "--output", str(tmp_path / "m.txt")]) == 1
    assert "--output" in _err(capsys) and not (tmp_path / "m.txt").exists()
    assert main(["eval", "--checkpoint", str(path), "--batch-size", "0"]) == 1
    assert "--batch-size must be >= 1" in _err(capsys)


def test_data_root_message(tmp_path, ckpt, capsys):
    path, _ = ckpt
    assert main(["eval", "--checkpoint", str(path), "--data-root", str(tmp_path)]) == 1
    assert "--data-root does not apply: " in (err := _err(capsys)) and "generated data (synthetic_seg)" in err


def test_predict_options_are_checked(tmp_path, ckpt, capsys):
    path, frames = ckpt
    base = ["predict", "--checkpoint", str(path), "--input", *frames]
    for n in ("-5", "0"):
        assert main([*base, "--output", str(tmp_path / "p.npz"), "--num-points", n]) == 1
        assert f"--num-points must be >= 1, got {n}" in _err(capsys)
    assert main([*base, "--output", str(tmp_path / "p.txt")]) == 1
    assert "--output" in (err := _err(capsys)) and "must end in .npz or .ply" in err and not (tmp_path / "p.txt").exists()
    assert main([*base, "--output", str(tmp_path)]) == 1
    assert "is a folder" in _err(capsys)
    assert main(["predict", "--checkpoint", str(path), "--input", str(tmp_path), frames[0], "--output",
                 str(tmp_path / "p.npz")]) == 1
    assert f"--input {tmp_path} is a folder: predict reads one point file per frame" in _err(capsys)
    assert main([*base, "--output", str(tmp_path / "p.npz")]) == 0  # and the good call works


def test_folders_and_files_are_named_for_what_they_are(tmp_path, ckpt, capsys):
    path, _ = ckpt
    assert main(["train", "--config", str(tmp_path)]) == 1
    assert f"config file {tmp_path} is a folder; expected a YAML file" in _err(capsys)
    assert main(["eval", "--checkpoint", str(tmp_path)]) == 1
    assert f"checkpoint {tmp_path} is a folder; expected a .pt file" in _err(capsys)
    assert main(["data", "prepare", "msr_action", "--raw", str(path), "--out", str(tmp_path / "o")]) == 1
    assert f"raw folder {path} is a file; expected a folder" in _err(capsys)
    assert main(["data", "prepare", "msr_action", "--raw", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    assert "does not exist" in _err(capsys)


def test_predict_writes_a_labelled_ply_and_class_names(tmp_path, ckpt, capsys):
    """A viewer-ready .ply of the newest frame with a label property and the class names in
    its header; the .npz carries the names too."""
    plyfile = pytest.importorskip("plyfile")
    path, frames = ckpt
    assert main(["predict", "--checkpoint", str(path), "--input", *frames, "--output", str(tmp_path / "p.ply")]) == 0
    assert main(["predict", "--checkpoint", str(path), "--input", *frames, "--output", str(tmp_path / "p.npz")]) == 0
    ply = plyfile.PlyData.read(str(tmp_path / "p.ply"))
    v = ply["vertex"]
    with np.load(tmp_path / "p.npz") as z:
        names = z["class_names"].tolist()
        np.testing.assert_array_equal(np.asarray(v["label"]), z["labels"])
        np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1), z["points_2"])
    assert names[:2] == ["ground", "building"]
    assert any(c == f"class 1 {names[1]}" for c in ply.comments)
