"""A network runs on a user's frames the way it was trained: the checkpoint records its training
frames' points and span; frames spanning far more run in tiles of that extent (the real
Argoverse 2 sweep: 134 x 64 m against a network trained on 5 m scenes), or are refused by name."""

import numpy as np
import pytest

from meteornet.cli import main
from meteornet.engine.extent import FAR, frame_span, plan, recorded_inputs, run_tiles, training_inputs

from .helpers import tiny_run

AV2 = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "real" / "av2_7fab2350"
TRAINED = {"points_per_frame": 64, "span_m": [5.0, 5.0]}


@pytest.fixture(scope="module")
def flow_ckpt(tmp_path_factory):
    return tiny_run("flow", tmp_path_factory.mktemp("extent") / "run", "model.name=flownet3d", "num_frames=2")


def test_the_span_is_robust_to_stray_points():
    rng = np.random.default_rng(0)
    f = rng.uniform(-3, 3, (1000, 3))
    f[0] = (150, 110, 0)  # one stray return
    np.testing.assert_allclose(frame_span(f), [6, 6], atol=0.2)


def test_the_checkpoint_records_what_it_was_trained_on(flow_ckpt):
    from meteornet.engine.run import load_run

    run = load_run(flow_ckpt)
    rec = run.state["extra"]["inputs"]
    assert rec["points_per_frame"] == 64 and rec["items"] == 4
    # the same figure from the training items themselves
    again = training_inputs(run.dataset("train"))
    assert again["span_m"] == rec["span_m"] and 3 < min(rec["span_m"]) and max(rec["span_m"]) < 7
    assert recorded_inputs(run)["source"] == "checkpoint"
    del run.state["extra"]["inputs"]  # an older checkpoint of generated data: two items made again
    old = recorded_inputs(run)
    assert old["source"] == "training items remade" and old["points_per_frame"] == 64
    np.testing.assert_allclose(old["span_m"], rec["span_m"], rtol=0.3)


def test_the_plan_names_what_differs_and_the_option_to_pass():
    rng = np.random.default_rng(0)
    like, wide, small = (rng.uniform(-h, h, (500, 3)) for h in (2.5, 50.0, 0.5))
    assert plan([like], TRAINED, "seg").side is None and plan([like], TRAINED, "seg").note is None
    p = plan([wide], TRAINED, "flow")
    assert p.side == 5.0 and "the frames span 97.7 x 97.8 m" in p.note and "run in tiles of 5 x 5 m" in p.note
    with pytest.raises(ValueError, match=r"trained on frames of 5 x 5 m \(64 points each\): squeezed whole .* "
                                         r"\(tiling=auto, the default\), or pass ignore_extent=True"):
        plan([wide], TRAINED, "flow", tiling="off")
    assert "run whole all the same" in plan([wide], TRAINED, "flow", ignore_extent=True).note
    with pytest.raises(ValueError, match="a classifier labels a whole sequence and cannot run in tiles"):
        plan([wide], TRAINED, "cls")
    assert "a crop of such a scene" in plan([small], TRAINED, "seg").note  # said, not refused
    assert plan([like], None, "seg").note.endswith("does not record the extent it was trained on: the frames are run whole")
    with pytest.raises(ValueError, match="--tiling 'sideways': use auto, on or off"):
        plan([like], TRAINED, "seg", tiling="sideways", names={"tiling": "--tiling ", "ignore": "--ignore-extent"})
    assert FAR == 2.0


def test_tiles_give_every_point_an_answer_and_move_with_the_frames(flow_ckpt):
    """Every point of an occupied tile gets a finite flow; a sparse tile's points NaN (counted);
    the grid starts at the frames' corner, so moving the frames by whole tiles changes nothing."""
    from meteornet.engine.predict import _Loaded

    loaded = _Loaded(flow_ckpt, "cpu", None)
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 20, (3000, 3)).astype(np.float32)
    a[:, 2] = rng.uniform(0, 1, 3000)
    lone = np.array([[40.0, 40.0, 0.5]], np.float32)  # a tile of its own with one point
    f0, f1 = np.concatenate([a, lone]), np.concatenate([a + [0.2, 0, 0], lone]).astype(np.float32)
    got = run_tiles(loaded, [f0, f1], 5.0, np.random.default_rng(0), reference=0)
    assert got["tiles"] == 16 and got["tiles_skipped"] == 1
    assert np.isfinite(got["flow"][:-1]).all() and np.isnan(got["flow"][-1]).all()
    moved = [f + np.array([10.0, -15.0, 0.0], np.float32) for f in (f0, f1)]
    again = run_tiles(loaded, moved, 5.0, np.random.default_rng(0), reference=0)
    np.testing.assert_allclose(again["flow"], got["flow"], atol=1e-5)


@pytest.mark.slow
def test_a_real_sweep_runs_in_tiles_through_the_cli(flow_ckpt, tmp_path, capsys):
    """The Argoverse 2 log streamed through a network trained on 5 m scenes: in tiles, every
    point with an answer of a plausible size (not the tens of metres a squeezed sweep gave);
    --tiling off refuses, --ignore-extent runs it whole and says so."""
    pytest.importorskip("pyarrow")
    out = tmp_path / "f.npz"
    assert main(["predict", "--stream", "--checkpoint", str(flow_ckpt), "--input", str(AV2), "--output", str(out)]) == 0
    io = capsys.readouterr()
    assert "note: the frames span 134 x 63.8 m;" in io.err and "run in tiles of" in io.err
    assert "1 window ->" in io.out and "every window in tiles" in io.out
    with np.load(out) as z:
        flow, tiles = z["flow_1"], z["tiles_1"]
        assert flow.shape == (24808, 3) and float(z["tile_side_m"]) > 4
    assert np.isfinite(flow).all(1).mean() > 0.9 and tiles[0] > 50
    assert np.nanmedian(np.linalg.norm(flow, axis=1)) < 2.0
    assert main(["predict", "--stream", "--checkpoint", str(flow_ckpt), "--input", str(AV2), "--output",
                 str(tmp_path / "g.npz"), "--tiling", "off"]) == 1
    err = capsys.readouterr().err
    assert "squeezed whole into 64 points" in err and "(--tiling auto, the default), or pass --ignore-extent" in err
    assert not (tmp_path / "g.npz").exists()
    # point files of the same pair: the same rule
    from meteornet.sources import open_source

    files = []
    for i, fr in enumerate(open_source(AV2)):
        np.save(tmp_path / f"s{i}.npy", fr.points)
        files.append(str(tmp_path / f"s{i}.npy"))
    assert main(["predict", "--checkpoint", str(flow_ckpt), "--input", *files, "--output", str(tmp_path / "p.npz"),
                 "--ignore-extent"]) == 0
    assert "run whole all the same (--ignore-extent)" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(flow_ckpt), "--input", *files, "--output", str(tmp_path / "t.npz")]) == 0
    with np.load(tmp_path / "t.npz") as z:
        assert int(z["tiles"]) > 50 and z["flow"].shape == (24808, 3)


@pytest.mark.slow
def test_show_draws_a_real_sweep_in_tiles_beside_its_true_flow(flow_ckpt, tmp_path, capsys):
    pytest.importorskip("pyarrow")
    pytest.importorskip("matplotlib")
    from meteornet.cli.run_commands import _true_flow
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair
    from meteornet.stream.predict import predict_stream

    assert main(["show", "--checkpoint", str(flow_ckpt), "--input", str(AV2), "--output", str(tmp_path / "f.png")]) == 0
    io = capsys.readouterr()
    assert "meteornet show: note: the frames span 134 x 63.8 m" in io.err and "window 0" in io.out
    res = predict_stream(flow_ckpt, AV2, None)["result"]
    np.testing.assert_array_equal(_true_flow(str(AV2), res, 1), read_av2_flow_pair(AV2).flow)  # drawn beside it
