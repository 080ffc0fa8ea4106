"""Pictures: a Rerun recording read back with Rerun's own reader; PNG / GIF sizes and colours."""

import numpy as np
import pytest

from meteornet.show import PALETTE, write_picture, write_rerun


def _frames(n=3, points=200, seed=0):
    g = np.random.default_rng(seed)
    out = []
    for i in range(n):
        p = g.random((points, 3)) * 10
        lab = (p[:, 0] > 5).astype(int) + 2 * (p[:, 1] > 5)
        out.append({"points": p, "labels": lab, "truth": np.roll(lab, 1), "flow": np.full((points, 3), 0.3),
                    "timestamp": 0.1 * i})
    return out


@pytest.mark.slow
def test_rerun_recording(tmp_path):
    rr = pytest.importorskip("rerun")
    path = write_rerun(_frames(), tmp_path / "seq.rrd", classes=["a", "b", "c", "d"])
    store = rr.chunk.RrdReader(path).store()
    entities = set(store.schema().entity_paths())
    assert {"/world/prediction", "/world/truth", "/world/flow"} <= entities
    rows = {}
    for chunk in store.stream():
        if not chunk.is_static and "frame" in chunk.timeline_names:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows == {"/world/prediction": 3, "/world/truth": 3, "/world/flow": 3}
    assert "AnnotationContext" in str(store.schema())  # the class legend


@pytest.mark.parametrize("view", ["bev", "perspective"])
def test_png_has_the_size_and_the_class_colours(tmp_path, view):
    from PIL import Image

    path = write_picture(_frames(), tmp_path / "f.png", view=view, classes=["a", "b", "c", "d"], size=(800, 400))
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape == (400, 800, 3)
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    for c in range(4):  # every class's colour is drawn
        assert any(np.abs(np.array(px) - PALETTE[c].astype(int)).max() <= 8 for px in colours), f"class {c} missing"


def test_gif_has_a_frame_per_sample_and_bad_input_is_named(tmp_path):
    from PIL import Image

    path = write_picture(_frames(4), tmp_path / "f.gif", size=(400, 200))
    assert Image.open(path).n_frames == 4
    with pytest.raises(ValueError, match="a picture is a .png .* or a .gif"):
        write_picture(_frames(), tmp_path / "f.jpg")
    bad = _frames(1)
    bad[0]["labels"] = bad[0]["labels"][:5]
    with pytest.raises(ValueError, match="frame 0: labels has 5 entries for 200 points"):
        write_picture(bad, tmp_path / "g.png")


@pytest.mark.slow
def test_the_show_command_draws_a_trained_run(tmp_path, capsys):
    pytest.importorskip("rerun")
    from PIL import Image

    from meteornet.cli import main

    from .engine.helpers import tiny_run

    ckpt = str(tiny_run("seg", tmp_path / "run", "train.epochs=1", "data.test_size=3"))
    assert main(["show", "--checkpoint", ckpt, "--output", str(tmp_path / "s.gif"), "--count", "3"]) == 0
    assert Image.open(tmp_path / "s.gif").n_frames == 3
    assert main(["show", "--checkpoint", ckpt, "--output", str(tmp_path / "s.rrd"), "--count", "2"]) == 0
    assert "wrote" in capsys.readouterr().out and (tmp_path / "s.rrd").stat().st_size > 0
    assert main(["show", "--checkpoint", ckpt, "--output", str(tmp_path / "s.gif"), "--index", "2", "--count", "2"]) == 1
    assert "--index 2 --count 2: the test split has 3 samples" in capsys.readouterr().err
    # a .png holds one sample: the one --index names, and the message says which
    assert main(["show", "--checkpoint", ckpt, "--output", str(tmp_path / "q.png"), "--index", "1"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'q.png'} (test sample 1)"
    assert main(["show", "--checkpoint", ckpt, "--output", str(tmp_path / "r.png"), "--count", "4"]) == 1
    assert "a .png holds one sample; write a .gif or .rrd for --count 4" in capsys.readouterr().err
    assert not (tmp_path / "r.png").exists()


def test_clouds_side_by_side_and_the_show_command_without_a_checkpoint(tmp_path, capsys):
    from PIL import Image

    from meteornet.cli import main
    from meteornet.show import write_clouds

    g = np.random.default_rng(1)
    a, b = g.normal(0, 20, (3000, 3)), g.normal(0, 5, (500, 3))
    write_clouds([("a", a), ("b", b)], tmp_path / "c.png", extent=30, panel=(300, 200))
    assert Image.open(tmp_path / "c.png").size == (600, 200)
    with pytest.raises(ValueError, match="points must have shape"):
        write_clouds([("a", a[:, :2])], tmp_path / "d.png")
    with pytest.raises(ValueError, match="writes a .png"):
        write_clouds([("a", a)], tmp_path / "d.gif")
    assert not (tmp_path / "d.png").exists() and not (tmp_path / "d.gif").exists()
    # recordings side by side: two folders of KITTI-style frames
    for name, pts in (("one", a), ("two", b)):
        (tmp_path / name).mkdir()
        for k in range(2):
            np.hstack([pts + k, np.zeros((len(pts), 1))]).astype(np.float32).tofile(tmp_path / name / f"{k:06d}.bin")
    out = tmp_path / "s.png"
    assert main(["show", "--input", str(tmp_path / "one"), "--input", str(tmp_path / "two"), "--index", "1",
                 "--extent", "40", "--output", str(out)]) == 0
    assert "frame 1 of" in capsys.readouterr().out and Image.open(out).size == (1120, 560)
    assert main(["show", "--input", str(tmp_path / "one"), "--index", "2", "--output", str(tmp_path / "t.png")]) == 1
    assert f"--index 2: {tmp_path / 'one'} has fewer frames" in capsys.readouterr().err
    assert main(["show", "--output", str(tmp_path / "t.png")]) == 1
    assert "show needs --checkpoint (a run's predictions) or --input" in capsys.readouterr().err
    assert main(["show", "--input", str(tmp_path / "one"), "--output", str(tmp_path / "t.gif")]) == 1
    assert "--output" in capsys.readouterr().err
    assert main(["show", "--input", str(tmp_path / "one"), "--extent", "0", "--output", str(tmp_path / "t.png")]) == 1
    assert "--extent must be > 0 metres, got 0.0" in capsys.readouterr().err
    assert not (tmp_path / "t.png").exists() and not (tmp_path / "t.gif").exists()


def test_the_view_is_robust_to_a_stray_return_and_takes_an_extent():
    from meteornet.show import view_limits

    g = np.random.default_rng(0)
    p = g.uniform(-10, 10, (5000, 3))
    p[0] = (150, 110, 0)  # one outlier
    (x0, x1), (y0, y1), _ = view_limits(p)
    assert -11 < x0 < -9 and 9 < x1 < 11 and -11 < y0 < -9 and 9 < y1 < 11
    (x0, x1), (y0, y1), _ = view_limits(p, extent=30)
    assert x0 == pytest.approx(-30 - 0.03 * 60, abs=1) and y1 == pytest.approx(31.8, abs=1)


def test_flow_panels_show_truth_prediction_and_error_with_one_scale(tmp_path):
    """Where a frame has true flow: three panels, truth | prediction | error (prediction - truth),
    one arrow scale and colour range for all (the 95th-percentile magnitude at 4 % of the view)."""
    from PIL import Image

    from meteornet.show import ARROW_SHARE, _flow_scale, _panels

    g = np.random.default_rng(1)
    p = g.uniform(0, 100, (3000, 3))
    true = np.tile([0.1, 0.0, 0.0], (3000, 1))
    pred = true + g.normal(0, 0.02, (3000, 3))
    f = {"points": p, "flow": pred, "true_flow": true}
    names = [n for n, _, _ in _panels(f)]
    assert names == ["true flow", "predicted flow", "error"]
    np.testing.assert_allclose(_panels(f)[2][1], pred - true)
    limits = [(0, 100), (0, 100), (0, 1)]
    scale, top = _flow_scale(_panels(f), limits)
    assert top == pytest.approx(np.percentile(np.linalg.norm(np.concatenate([true, pred, pred - true])[:, :2], axis=1), 95))
    assert top / scale == pytest.approx(ARROW_SHARE * 100)  # the top arrow drawn 4 m long on a 100 m view
    path = write_picture([f], tmp_path / "f.png", size=(1200, 400))
    assert np.asarray(Image.open(path)).shape[:2] == (400, 1200)


def test_show_takes_the_reader_options_and_names_them(tmp_path, capsys):
    """Every verb that reads recordings takes the same reader options; without --input they are
    refused by name; --extent draws with a checkpoint too."""
    from meteornet.cli import main

    real = __import__("pathlib").Path(__file__).resolve().parent / "data" / "real"
    frames = real / "ouster_os0_10scans" / "velodyne"
    assert main(["show", "--input", str(frames), "--output", str(tmp_path / "a.png"), "--keep-invalid",
                 "--bin-fields", "kitti", "--extent", "20"]) == 0
    capsys.readouterr()
    assert main(["show", "--input", str(frames), "--output", str(tmp_path / "b.png"), "--topic", "/points"]) == 1
    assert "--topic applies to bags and MCAP files" in capsys.readouterr().err
    assert main(["show", "--checkpoint", str(tmp_path / "none.pt"), "--output", str(tmp_path / "c.png"),
                 "--keep-invalid"]) == 1
    assert "--keep-invalid applies with --input (a recording)" in capsys.readouterr().err
    assert main(["show", "--checkpoint", str(tmp_path / "none.pt"), "--output", str(tmp_path / "c.png"),
                 "--extent", "-3"]) == 1
    assert "--extent must be > 0 metres, got -3.0" in capsys.readouterr().err
