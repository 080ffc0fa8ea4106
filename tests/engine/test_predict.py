"""`meteornet predict` with feature channels and with chained-flow checkpoints (backward flow
from files or estimated by a two-frame scene-flow checkpoint)."""

import numpy as np
import pytest
import torch

from meteornet.config import as_run_config

from meteornet.cli import main
from meteornet.data.formats.point_files import read_points, read_vectors
from meteornet.engine.checkpoint import save_checkpoint
from meteornet.engine.predict import predict
from meteornet.engine.build import build_model
from meteornet.ops import chain_flow

from .helpers import tiny_config

N = 64  # the tiny configs' points per frame: frames of exactly N points are fed unchanged


def _checkpoint(tmp_path, task, name, *more):
    torch.manual_seed(0)
    cfg = tiny_config(task, tmp_path / name, *more)
    model = build_model(as_run_config(cfg))
    path = tmp_path / f"{name}.pt"
    save_checkpoint(path, model=model, config=cfg, epoch=1, step=0)
    return path, model.eval()


def _frames(tmp_path, T, cols=3, seed=0):
    rng = np.random.default_rng(seed)
    # distinct points in a 12 m box; frame t moves by +0.3 m in x per frame
    base = rng.uniform(-6, 6, (N, 3)).astype(np.float32)
    frames, files = [], []
    for t in range(T):
        f = np.concatenate([base + [0.3 * t, 0, 0], rng.uniform(0, 1, (N, cols - 3))], 1).astype(np.float32)
        path = tmp_path / f"frame{t}.npy"
        np.save(path, f)
        frames.append(f)
        files.append(str(path))
    return frames, files


def test_point_files_with_feature_channels(tmp_path):
    a = np.arange(24, dtype=np.float64).reshape(4, 6)
    np.save(tmp_path / "a.npy", a)
    assert np.array_equal(read_points(tmp_path / "a.npy"), a[:, :3].astype(np.float32))
    assert np.array_equal(read_points(tmp_path / "a.npy", 2), a[:, :5].astype(np.float32))
    with pytest.raises(ValueError, match="takes 4 feature channel.*has 3 column"):
        read_points(tmp_path / "a.npy", 4)
    np.savez(tmp_path / "b.npz", points=a[:, :3], rgb=a[:, 3:])
    assert np.array_equal(read_points(tmp_path / "b.npz", 3), a.astype(np.float32))
    np.savez(tmp_path / "c.npz", points=a[:, :3], features=a[:3, 3:])
    with pytest.raises(ValueError, match="does not match points"):
        read_points(tmp_path / "c.npz", 3)
    (tmp_path / "d.ply").write_text("ply\n")
    with pytest.raises(ValueError, match="read as xyz only"):
        read_points(tmp_path / "d.ply", 1)
    np.savez(tmp_path / "f.npz", backward_flow=a[:, :3])
    assert np.array_equal(read_vectors(tmp_path / "f.npz"), a[:, :3].astype(np.float32))
    np.save(tmp_path / "g.npy", np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="NaN"):
        read_vectors(tmp_path / "g.npy")


def test_predict_feeds_the_feature_columns(tmp_path):
    ck, model = _checkpoint(tmp_path, "seg", "feat", "model.in_channels=3")
    frames, files = _frames(tmp_path, 3, cols=6)
    out = predict(ck, files, tmp_path / "o.npz")
    seq = torch.from_numpy(np.stack(frames)).unsqueeze(0)
    with torch.no_grad():
        ref = model(seq[..., :3].contiguous(), seq[..., 3:].contiguous()).argmax(-1)[0]
        zero = model(seq[..., :3].contiguous(), torch.zeros_like(seq[..., 3:])).argmax(-1)[0]
    assert not torch.equal(ref, zero)  # the features matter to this model
    for t in range(3):
        assert np.array_equal(out[f"labels_{t}"], ref[t].numpy())
    assert main(["predict", "--checkpoint", str(ck), "--input", *files, "--output", str(tmp_path / "p.npz")]) == 0
    with np.load(tmp_path / "p.npz") as z:
        assert np.array_equal(z["labels"], ref[2].numpy())
    short = tmp_path / "short.npy"
    np.save(short, frames[0][:, :4])
    with pytest.raises(ValueError, match="takes 3 feature channel"):
        predict(ck, [str(short), *files[1:]], tmp_path / "x.npz")
    assert not (tmp_path / "x.npz").exists()


def test_predict_chained_with_backward_flow_files_and_a_flow_checkpoint(tmp_path, capsys):
    ck, model = _checkpoint(tmp_path, "seg", "chained", "model.grouping=chained")
    frames, files = _frames(tmp_path, 3)
    rng = np.random.default_rng(5)
    bflow = [np.zeros((N, 3), np.float32)] + [rng.normal(0, 3.0, (N, 3)).astype(np.float32) for _ in range(2)]
    bf_files = []
    for t in (1, 2):
        np.savez(tmp_path / f"bf{t}.npz", backward_flow=bflow[t])
        bf_files.append(str(tmp_path / f"bf{t}.npz"))
    out = predict(ck, files, tmp_path / "o.npz", backward_flow=bf_files)
    seq = torch.from_numpy(np.stack(frames)).unsqueeze(0)
    bf = torch.from_numpy(np.stack(bflow)).unsqueeze(0)
    with torch.no_grad():
        ref = model(seq, backward_flow=bf).argmax(-1)[0]
        other = model(seq, positions=chain_flow(seq, torch.zeros_like(bf))).argmax(-1)[0]
    assert not torch.equal(ref, other)  # the flow matters to this model
    for t in range(3):
        assert np.array_equal(out[f"labels_{t}"], ref[t].numpy())

    # estimated by a two-frame scene-flow model: saved, and the same as giving those flows as files
    fck, _ = _checkpoint(tmp_path, "flow", "flow2", "num_frames=2")
    est = predict(ck, files, tmp_path / "e.npz", flow_checkpoint=fck)
    assert est["backward_flow_1"].shape == (N, 3) and est["backward_flow_2"].shape == (N, 3)
    assert np.isfinite(est["backward_flow_2"]).all() and "backward_flow_0" not in est
    for t in (1, 2):
        np.save(tmp_path / f"est{t}.npy", est[f"backward_flow_{t}"])
    again = predict(ck, files, tmp_path / "a.npz", backward_flow=[str(tmp_path / f"est{t}.npy") for t in (1, 2)])
    assert np.array_equal(again["labels"], est["labels"])
    assert main(["predict", "--checkpoint", str(ck), "--input", *files, "--flow-checkpoint", str(fck),
                 "--output", str(tmp_path / "cli.npz")]) == 0
    assert "backward_flow_1 (64, 3)" in capsys.readouterr().out

    # what is wrong is named
    with pytest.raises(ValueError, match="needs the backward scene flow"):
        predict(ck, files, tmp_path / "x.npz")
    with pytest.raises(ValueError, match="needs the backward flow of 2 frame.*got 1 file"):
        predict(ck, files, tmp_path / "x.npz", backward_flow=bf_files[:1])
    np.save(tmp_path / "few.npy", bflow[1][:10])
    with pytest.raises(ValueError, match="backward flow of 10 points for frame 2, which has 64 points"):
        predict(ck, files, tmp_path / "x.npz", backward_flow=[str(tmp_path / "few.npy"), bf_files[1]])
    with pytest.raises(ValueError, match="not both"):
        predict(ck, files, tmp_path / "x.npz", backward_flow=bf_files, flow_checkpoint=fck)
    with pytest.raises(ValueError, match="needs a two-frame scene-flow model"):
        predict(ck, files, tmp_path / "x.npz", flow_checkpoint=ck)
    direct, _ = _checkpoint(tmp_path, "seg", "direct")
    with pytest.raises(ValueError, match="uses direct grouping: it takes no backward flow"):
        predict(direct, files, tmp_path / "x.npz", backward_flow=bf_files)
    assert not (tmp_path / "x.npz").exists()


def test_predict_chained_scene_flow_needs_no_flow_of_its_last_frame(tmp_path):
    ck, model = _checkpoint(tmp_path, "flow", "cflow", "model.grouping=chained")
    frames, files = _frames(tmp_path, 3)
    bflow = np.random.default_rng(2).normal(0, 0.3, (N, 3)).astype(np.float32)
    np.save(tmp_path / "bf1.npy", bflow)
    # the 12 m frames span over twice the tiny run's 5 m: run whole, as the reference below
    out = predict(ck, files, tmp_path / "o.npz", backward_flow=[str(tmp_path / "bf1.npy")], ignore_extent=True)
    assert "run whole all the same (ignore_extent=True)" in str(out["extent_note"])
    seq = torch.from_numpy(np.stack(frames)).unsqueeze(0)
    bf = torch.zeros(1, 3, N, 3)
    bf[0, 1] = torch.from_numpy(bflow)
    with torch.no_grad():
        ref = model(seq, backward_flow=bf)[0]
    assert out["flow"].shape == (N, 3)
    # the reference frame's points are fed unchanged; IDW from a point onto itself returns its value
    np.testing.assert_allclose(out["flow"], ref.numpy(), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"needs the backward flow of 1 frame\(s\) \(frames 2 of 3"):
        predict(ck, files, tmp_path / "x.npz", backward_flow=[str(tmp_path / "bf1.npy")] * 2)


def test_a_network_trained_on_icp_flows_estimates_them_by_icp_in_predict(tmp_path):
    ck, _ = _checkpoint(tmp_path, "seg", "icp", "model.grouping=chained", "data.backward_flow=icp")
    frames, files = _frames(tmp_path, 3)  # one rigid world moving +0.3 m in x per frame
    out = predict(ck, files, tmp_path / "o.npz")
    for t in (1, 2):
        np.testing.assert_allclose(out[f"backward_flow_{t}"], np.tile([-0.3, 0.0, 0.0], (N, 1)), atol=1e-4)
        np.save(tmp_path / f"bf{t}.npy", out[f"backward_flow_{t}"])
    given = predict(ck, files, tmp_path / "g.npz", backward_flow=[str(tmp_path / f"bf{t}.npy") for t in (1, 2)])
    for t in range(3):
        assert np.array_equal(out[f"labels_{t}"], given[f"labels_{t}"])
    assert "backward_flow_0" not in out
    from meteornet.stream import Stream

    assert Stream.from_checkpoint(ck).backward_flow == "icp"  # a stream of it estimates them too
    # a network trained on given flows, asked to estimate them by ICP: the same flows, from the command line too
    exact, _ = _checkpoint(tmp_path, "seg", "exact", "model.grouping=chained")
    with pytest.raises(ValueError, match="needs the backward scene flow.*--icp-backward-flow"):
        predict(exact, files, tmp_path / "x.npz")
    est = predict(exact, files, tmp_path / "e.npz", icp_backward_flow=True)
    assert np.array_equal(est["backward_flow_1"], out["backward_flow_1"])
    assert main(["predict", "--checkpoint", str(exact), "--input", *files, "--icp-backward-flow",
                 "--output", str(tmp_path / "cli.npz")]) == 0
    assert np.array_equal(np.load(tmp_path / "cli.npz")["labels"], est["labels"])
    with pytest.raises(ValueError, match="one way, not both: --backward-flow and --icp-backward-flow"):
        predict(exact, files, tmp_path / "x.npz", icp_backward_flow=True, backward_flow=[str(tmp_path / "bf1.npy")] * 2)
    direct, _ = _checkpoint(tmp_path, "seg", "direct")
    with pytest.raises(ValueError, match=r"uses direct grouping: it takes no backward flow \(--icp-backward-flow\)"):
        predict(direct, files, tmp_path / "x.npz", icp_backward_flow=True)
