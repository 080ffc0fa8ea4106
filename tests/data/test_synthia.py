import json

import numpy as np
import pytest
import torch

cv2 = pytest.importorskip("cv2", reason="the Synthia reader needs opencv-python-headless (the synthia extra)")

from meteornet.cli import main  # noqa: E402
from meteornet.data.real.synthia_prepare import check_synthia, prepare_synthia  # noqa: E402
from meteornet.data.real.synthia import (  # noqa: E402
    RAW_TO_LABEL,
    VIEWS,
    Synthia4D,
    read_file_list,
    read_pose,
    split_of,
    view_points,
)

# the fabricated folders hold a few frames of each split: the partial-split warning is expected
pytestmark = pytest.mark.filterwarnings("ignore:.*frames of the paper's:UserWarning")

H, W = 8, 12
F, CX, CY = 10.0, 6.0, 4.0


def _pose_file(path, translation):
    m = np.eye(4)
    m[:3, 3] = -np.asarray(translation)  # stored negated, column-major
    path.write_text(" ".join(f"{v:g}" for v in m.T.reshape(-1)))


def _sequence(raw, seq, frames, car_id=8):
    d = raw / seq
    (d / "CameraParams").mkdir(parents=True)
    (d / "CameraParams" / "intrinsics.txt").write_text(f"{F}\n0\n{CX}\n0\n{CY}\n")
    for k, view in enumerate(VIEWS):
        for sub in ("Depth", "RGB", "GT/LABELS", "CameraParams"):
            (d / sub / "Stereo_Left" / view).mkdir(parents=True)
        for fr in frames:
            name = f"{fr:06d}"
            depth = np.full((H, W, 3), 1000, np.uint16)  # 10 m
            depth[:, :, 0] = 1000 + 100 * k  # OpenCV's channel 0 holds the depth: 10, 11, 12, 13 m per view
            cv2.imwrite(str(d / "Depth" / "Stereo_Left" / view / f"{name}.png"), depth)
            rgb = np.zeros((H, W, 3), np.uint8)
            rgb[..., 2] = 255  # BGR: pure red
            cv2.imwrite(str(d / "RGB" / "Stereo_Left" / view / f"{name}.png"), rgb)
            lab = np.zeros((H, W, 3), np.uint16)
            lab[:, :, 2] = 3  # the class id is the first (red) channel: Road
            lab[0, :, 2] = 1  # Sky: dropped
            lab[1, :3, 2] = 13  # Reserved: dropped
            lab[2, :, 2] = car_id
            lab[3, 0, 2] = 0  # Void: ignored
            cv2.imwrite(str(d / "GT" / "LABELS" / "Stereo_Left" / view / f"{name}.png"), lab)
            _pose_file(d / "CameraParams" / "Stereo_Left" / view / f"{name}.txt", (1.0 + fr, 2.0, 3.0))


def test_known_pixel_pose_labels_and_splits(tmp_path):
    raw = tmp_path / "raw"
    _sequence(raw, "SYNTHIA-SEQS-01-DAWN", [0])
    p = raw / "SYNTHIA-SEQS-01-DAWN" / "CameraParams" / "Stereo_Left" / "Omni_F" / "000000.txt"
    np.testing.assert_array_equal(read_pose(p)[:3, 3], [1.0, 2.0, 3.0])
    world, rgb, ids, pose = view_points(raw / "SYNTHIA-SEQS-01-DAWN", "Omni_B", 0, (F, CX, CY))
    # pixel (u, v) = (2, 3), depth 10 m: camera (-(2 - 6) / 10 * 10, (3 - 4) / 10 * 10, 10) = (4, -1, 10), + (1, 2, 3)
    np.testing.assert_allclose(world[3 * W + 2], [5.0, 1.0, 13.0])
    assert rgb[0].tolist() == [255, 0, 0] and ids[0] == 1 and ids[2 * W] == 8
    assert RAW_TO_LABEL[[0, 2, 8, 12, 15]].tolist() == [-1, 0, 6, 10, 11]
    assert [split_of(s) for s in ("SYNTHIA-SEQS-01-DAWN", "SYNTHIA-SEQS-05-FOG", "SYNTHIA-SEQS-06-SUNSET",
                                  "SYNTHIA-SEQS-01-SUNSET", "SYNTHIA-SEQS-04-WINTERNIGHT")] == ["train", "val", "test", None, "train"]
    (tmp_path / "l.txt").write_text("SYNTHIA-SEQS-01-DAWN/Depth/Stereo_Left/Omni_B/000007.png 1\nSYNTHIA-SEQS-05-FOG-000002\n\n")
    assert read_file_list(tmp_path / "l.txt") == [("SYNTHIA-SEQS-01-DAWN", 7), ("SYNTHIA-SEQS-05-FOG", 2)]
    (tmp_path / "bad.txt").write_text("frame_7\n")
    with pytest.raises(ValueError, match="bad.txt:1: expected SYNTHIA-SEQS"):
        read_file_list(tmp_path / "bad.txt")


@pytest.mark.slow
def test_prepare_check_load_and_train(tmp_path, capsys):
    raw = tmp_path / "raw"
    for seq in ("SYNTHIA-SEQS-01-DAWN", "SYNTHIA-SEQS-05-FOG", "SYNTHIA-SEQS-06-SUNSET"):
        _sequence(raw, seq, [0, 1])
    _sequence(raw, "SYNTHIA-SEQS-01-SUNSET", [0])  # in no split
    out = tmp_path / "prepared"
    assert main(["data", "prepare", "synthia", "--raw", str(raw), "--out", str(out), "--points", "64", "--workers", "1"]) == 0
    report = capsys.readouterr().out
    assert "7 written" in report and "SYNTHIA-SEQS-01-SUNSET: prepared, but in none of the paper's splits" in report
    with np.load(out / "SYNTHIA-SEQS-01-DAWN-000001.npz") as z:
        pc, rgb, sem, center = z["pc"], z["rgb"], z["semantic"], z["center"]
    assert pc.shape == (64, 3) and sem.dtype == np.uint8
    np.testing.assert_allclose(center, [2.0, 2.0, 3.0])  # the last view's camera position at frame 1
    assert not np.isin(sem, [1, 13, 14]).any() and set(sem.tolist()) <= {0, 3, 8}
    np.testing.assert_allclose(rgb, np.tile([1.0, 0.0, 0.0], (64, 1)))
    assert set(np.round(pc[:, 2] - 3.0, 4).tolist()) <= {10.0, 11.0, 12.0, 13.0}  # each view's depth, + z offset 3
    assert len(np.unique(pc, axis=0)) == 64  # farthest point sampling picks distinct points
    assert check_synthia(out) == []

    ds = Synthia4D(out, "train", num_frames=3, num_points=16, train_split="train")  # 05-FOG held out
    assert len(ds) == 2
    # by default training takes train + 05-FOG (the original's trainval_raw.txt) and there is no val split
    assert [k[0] for k in Synthia4D(out, "train", 3, 16).keys].count("SYNTHIA-SEQS-05-FOG") == 2
    with pytest.raises(ValueError, match="05-FOG .* is training data with train_split='trainval'"):
        Synthia4D(out, "val", 2, 16)
    from meteornet.data.registry import dataset_splits
    assert dataset_splits({"name": "synthia"}) == ("train", "test")
    assert dataset_splits({"name": "synthia", "params": {"train_split": "train"}}) == ("train", "val", "test")
    item = ds[0]  # frame 0: the sequence start repeats it
    assert item["points"].shape == (3, 16, 3) and item["features"].shape == (3, 16, 3) and item["labels"].shape == (3, 16)
    assert ds._frames(0) == [("SYNTHIA-SEQS-01-DAWN", 0)] * 3 and ds._frames(1)[-2:] == [("SYNTHIA-SEQS-01-DAWN", 0), ("SYNTHIA-SEQS-01-DAWN", 1)]
    assert set(item["labels"].unique().tolist()) <= {-1, 1, 6}
    z = item["points"][..., 2]
    assert float(z.min()) >= 10.0 - 1e-4 and float(z.max()) <= 13.0 + 1e-4  # relative to the camera position
    assert torch.equal(ds[1]["points"], ds[1]["points"])
    assert len(Synthia4D(out, "val", 2, 16, train_split="train")) == 2 and len(Synthia4D(out, "test", 2, 16)) == 2

    run = tmp_path / "run"
    small = ["data.params.num_points=32", "model.npoints=[16,8,4,2]", "train.epochs=1", "train.batch_size=2",
             "log.progress=never", "log.tensorboard=false"]
    assert main(["train", "--preset", "synthia-seg-2f-direct", "--out", str(run), f"data.root={out}", *small]) == 0
    res = json.loads((run / "results.json").read_text())
    assert res["split"] == "test" and len(res["metrics"]["iou"]) == 12

    # chained-flow grouping reads the backward flow of every prepared point from flow_root
    capsys.readouterr()
    assert main(["train", "--preset", "synthia-seg-2f-chained", "--out", str(tmp_path / "c0"), f"data.root={out}", *small]) != 0
    assert "chained-flow grouping needs the backward flow" in capsys.readouterr().err
    flow = tmp_path / "flow"
    flow.mkdir()
    for f in out.glob("*.npz"):
        np.savez(flow / f.name, backward_flow=np.zeros((64, 3), np.float32))
    assert main(["train", "--preset", "synthia-seg-2f-chained", "--out", str(tmp_path / "c1"), f"data.root={out}",
                 f"data.params.flow_root={flow}", *small]) == 0
    assert Synthia4D(out, "train", 2, 16, flow_root=flow)[1]["backward_flow"].shape == (2, 16, 3)

    # damage
    with np.load(out / "SYNTHIA-SEQS-01-DAWN-000001.npz") as zz:
        d = dict(zz)
    np.savez(out / "SYNTHIA-SEQS-01-DAWN-000002.npz", **{**d, "semantic": np.ones(64, np.uint8)})
    np.savez(out / "SYNTHIA-SEQS-01-DAWN-000003.npz", **{**d, "pc": d["pc"][:10]})
    np.savez(out / "SYNTHIA-SEQS-01-DAWN-000004.npz", **{k: v for k, v in d.items() if k != "center"})
    np.savez(out / "SYNTHIA-SEQS-01-DAWN-000005.npz", **{**d, "pc": d["pc"] + 100.0})
    for f in out.glob("SYNTHIA-SEQS-06-*"):
        f.unlink()
    text = "\n".join(check_synthia(out))
    assert "000002.npz: holds Sky / Reserved points (ids [1])" in text
    assert "000003.npz: shapes pc (10, 3)" in text
    assert "000004.npz: lacks key(s) center" in text
    assert "000005.npz: points beyond the 25 m crop" in text
    assert "the test split (06-SPRING, 06-SUNSET) has no frame" in text


def test_backward_flow_estimation_feeds_chained_grouping(tmp_path, capsys):
    raw = tmp_path / "raw"
    _sequence(raw, "SYNTHIA-SEQS-01-DAWN", [0, 1, 2])
    _sequence(raw, "SYNTHIA-SEQS-06-SUNSET", [0])
    out = tmp_path / "prepared"
    assert prepare_synthia(raw, out, workers=1, progress=False, num_points=64).failed == []
    ck = tmp_path / "fn3d"
    assert main(["train", "--preset", "flow-synthetic-quick", "--out", str(ck), "model.name=flownet3d", "num_frames=2",
                 "model.npoints=[16,8,4,2]", "data.params.num_points=32", "data.train_size=4", "data.val_size=2",
                 "data.test_size=2", "train.epochs=1", "train.batch_size=2", "log.progress=never",
                 "log.tensorboard=false"]) == 0
    flow = tmp_path / "flow"
    assert main(["data", "flow", "synthia", "--checkpoint", str(ck / "best.pt"), "--root", str(out), "--out", str(flow)]) == 0
    assert "2 written, 0 kept (already there), 2 first frames (zero flow)" in capsys.readouterr().out
    with np.load(flow / "SYNTHIA-SEQS-01-DAWN-000000.npz") as z:
        assert (z["backward_flow"] == 0).all() and z["backward_flow"].shape == (64, 3)
    with np.load(flow / "SYNTHIA-SEQS-01-DAWN-000002.npz") as z:
        bf = z["backward_flow"]
    assert bf.shape == (64, 3) and np.isfinite(bf).all() and np.abs(bf).max() > 0
    assert main(["data", "flow", "synthia", "--checkpoint", str(ck / "best.pt"), "--root", str(out), "--out", str(flow)]) == 0
    assert "0 written, 4 kept" in capsys.readouterr().out
    item = Synthia4D(out, "train", 3, 16, flow_root=flow)[2]
    assert item["backward_flow"].shape == (3, 16, 3) and item["backward_flow"].abs().max() > 0
    seg = tmp_path / "seg"
    assert main(["train", "--preset", "seg-synthetic-quick", "--out", str(seg), "num_frames=2", "model.npoints=[16,8,4,2]",
                 "data.params.num_points=32", "data.train_size=2", "data.val_size=1", "data.test_size=1",
                 "train.epochs=1", "train.batch_size=2", "log.progress=never", "log.tensorboard=false"]) == 0
    from meteornet.engine.offline_flow import backward_flow_synthia

    with pytest.raises(ValueError, match="seg model on 2 frame.*needs a two-frame scene-flow model"):
        backward_flow_synthia(seg / "best.pt", out, tmp_path / "x")


def test_default_splits_are_the_released_lists():
    """The original's train_raw.txt / val_raw.txt / test_raw.txt: 19,888 / 815 / 1,886 frames,
    01-WINTERNIGHT in train, and the frames those lists leave out stay out."""
    from meteornet.data.real.synthia import SPLIT_FRAMES, SPLITS, released_split

    sets = {k: released_split(k) for k in ("train", "val", "test")}
    assert {k: len(v) for k, v in sets.items()} == SPLIT_FRAMES == {"train": 19888, "val": 815, "test": 1886}
    assert not (sets["train"] & sets["val"]) and not (sets["train"] & sets["test"]) and not (sets["val"] & sets["test"])
    train = sets["train"]
    assert sum(1 for s, _ in train if s == "SYNTHIA-SEQS-01-WINTERNIGHT") == 964
    assert ("SYNTHIA-SEQS-02-NIGHT", 0) not in train and ("SYNTHIA-SEQS-02-NIGHT", 719) in train
    assert ("SYNTHIA-SEQS-02-WINTER", 897) not in train and ("SYNTHIA-SEQS-02-WINTER", 1023) in train
    assert ("SYNTHIA-SEQS-06-SUNSET", 477) not in sets["test"] and ("SYNTHIA-SEQS-06-SUNSET", 841) in sets["test"]
    assert {s for s, _ in train} == {f"SYNTHIA-SEQS-{t}" for t in SPLITS["train"]}


def test_a_partial_split_loads_with_a_warning_and_unlisted_frames_stay_out(tmp_path):
    for seq, fr in (("SYNTHIA-SEQS-02-NIGHT", 0), ("SYNTHIA-SEQS-02-NIGHT", 1), ("SYNTHIA-SEQS-02-NIGHT", 2)):
        np.savez(tmp_path / f"{seq}-{fr:06d}.npz", pc=np.zeros((4, 3), np.float32), rgb=np.zeros((4, 3), np.float32),
                 semantic=np.full(4, 2, np.uint8), center=np.zeros(3, np.float32))
    with pytest.warns(UserWarning, match="holds 2 of the 20703 frames of the paper's trainval split"):
        ds = Synthia4D(tmp_path, "train", 2, 4)
    assert [k for k in ds.keys] == [("SYNTHIA-SEQS-02-NIGHT", 1), ("SYNTHIA-SEQS-02-NIGHT", 2)]


def test_prepare_thins_by_the_released_rate_before_fps(tmp_path, monkeypatch):
    """Default 1 in 16 (the released command's downsample_rate), ``--downsample`` changes it:
    the farthest point sampling sees len / rate points (never fewer than --points)."""
    import meteornet.data.real.synthia_prepare as synthia

    raw = tmp_path / "raw"
    _sequence(raw, "SYNTHIA-SEQS-01-DAWN", [0])
    seen = []
    real = synthia.fps_indices
    monkeypatch.setattr(synthia, "fps_indices", lambda pc, n: seen.append(len(pc)) or real(pc, n))
    total = 4 * (H * W - W - 3)  # four views of H x W pixels less the Sky row and 3 Reserved pixels
    for extra, want in (([], max(8, total // 16)), (["--downsample", "2"], total // 2)):
        out = tmp_path / f"out{len(extra)}"
        assert main(["data", "prepare", "synthia", "--raw", str(raw), "--out", str(out), "--points", "8", "--workers", "1",
                     *extra]) == 0
        assert seen[-1] == want, (extra, seen)
