import numpy as np
import pytest
import torch

from meteornet.cli import main
from meteornet.data.real.msr_action import (
    MSRAction3D,
    backproject,
    read_depth_bin,
    read_video,
    resample_indices,
)
from meteornet.data.real.msr_action import check_msr_action, parse_name, prepare_msr_action


def write_bin(path, depth):
    """depth (frames, H, W) -> the raw MSRAction3D .bin layout."""
    f, h, w = depth.shape
    path.write_bytes(np.array([f, w, h], "<u4").tobytes() + depth.astype("<u4").tobytes())


def make_raw(folder, subjects=(1, 6), frames=3, seed=0):
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for a in range(1, 21):
        for s in subjects:
            d = rng.integers(1500, 3000, (frames, 6, 8)) * (rng.uniform(size=(frames, 6, 8)) < 0.6)
            d[:, 0, 0] = 0
            d[:, 2, 3] = 2000 + a  # at least one known pixel per frame
            write_bin(folder / f"a{a:02d}_s{s:02d}_e01_sdepth.bin", d)
    return folder


def test_backprojection_of_a_known_pixel(tmp_path):
    depth = np.zeros((1, 4, 6), np.uint32)
    depth[0, 1, 5] = 2800  # row v=1, column u=5, in a 6 x 4 image
    write_bin(tmp_path / "a01_s01_e01_sdepth.bin", depth)
    d = read_depth_bin(tmp_path / "a01_s01_e01_sdepth.bin")
    assert d.shape == (1, 4, 6) and d[0, 1, 5] == 2800
    pts = backproject(d[0])
    assert pts.shape == (1, 3)
    np.testing.assert_allclose(pts[0], [(5 - 3) / 280 * 2800, (1 - 2) / 280 * 2800, 2800], rtol=1e-6)  # [20, -10, 2800]


def test_truncated_bin_names_the_file(tmp_path):
    p = tmp_path / "a01_s01_e01_sdepth.bin"
    p.write_bytes(np.array([2, 4, 4], "<u4").tobytes() + b"\x00" * 10)
    with pytest.raises(ValueError, match=r"a01_s01_e01_sdepth\.bin: header says 2 frames of 4 x 4"):
        read_depth_bin(p)


def test_prepare_check_load_and_train(tmp_path, capsys):
    raw = make_raw(tmp_path / "raw")
    (raw / "a03_s02_e01_sdepth.bin").write_bytes(b"\x01\x00")  # a damaged video
    (raw / "readme.txt").write_text("not a video")
    out = tmp_path / "prepared"
    s = prepare_msr_action(raw, out, workers=2, progress=False)
    assert len(s.written) == 40 and [n for n, _ in s.failed] == ["a03_s02_e01_sdepth.bin"]
    assert "too short for the 12-byte header" in s.failed[0][1]
    assert ("readme.txt", "not an MSRAction3D depth video (aXX_sYY_eZZ_sdepth.bin)") in s.skipped
    again = prepare_msr_action(raw, out, workers=1, progress=False)  # resumable: finished outputs are kept
    assert not again.written and len([x for x in again.skipped if x[1].endswith("exists")]) == 40
    assert not list(out.glob(".*.tmp"))
    frames = read_video(out / "a05_s06_e01_sdepth.npz")
    assert len(frames) == 3 and all(f.shape[1] == 3 for f in frames)
    depth = read_depth_bin(raw / "a05_s06_e01_sdepth.bin")
    np.testing.assert_array_equal(frames[1], backproject(depth[1]))
    assert check_msr_action(out) == []

    train = MSRAction3D(out, "train", num_frames=2, num_points=64)
    test = MSRAction3D(out, "test", num_frames=2, num_points=64)
    assert len(train.files) == 20 and len(test.files) == 20
    assert len(train) == 20 * 2  # 3 frames, clips of 2 at stride 1: 2 per video
    item = test[2 * 4 + 1]  # video a05_s06 (index 4), clip starting at frame 1
    assert int(item["label"]) == 4 and int(item["clip_start"]) == 1 and item["points"].shape == (2, 64, 3)
    video = read_video(test.files[4])
    first = {tuple(np.round(p, 4)) for p in (video[1] / 300).tolist()}
    assert {tuple(np.round(p, 4)) for p in item["points"][0].double().tolist()} <= first  # frame 1's points / 300
    assert torch.equal(test[9]["points"], test[9]["points"])  # the same points every time

    run = tmp_path / "run"
    rc = main(["train", "--preset", "msr-action-4f", "--out", str(run), f"data.root={out}", "num_frames=2",
               "data.params.num_points=32", "model.npoints=[32,16,8]", "model.mlps=[[8,8],[8,16],[16,16],[16,32]]",
               "train.epochs=1", "train.batch_size=8", "log.progress=never", "log.tensorboard=false"])
    assert rc == 0
    res = __import__("json").loads((run / "results.json").read_text())
    assert res["split"] == "test" and res["metrics"]["num_sequences"] == 20 and res["metrics"]["num_clips"] == 40
    # MSRAction3D has no val split: a final evaluation on it is refused before training, naming the splits
    assert main(["train", "--preset", "msr-action-4f", "--out", str(tmp_path / "r2"), f"data.root={out}",
                 "eval.split=val"]) == 1
    assert "eval.split=val, but msr_action has the splits train, test: set eval.split" in capsys.readouterr().err
    assert not (tmp_path / "r2").exists()


def test_videos_shorter_than_a_clip_give_no_clip_unless_padded(tmp_path):
    """The original's index map, range(0, frames - (T - 1)), has no clip for a video shorter
    than T frames; pad_short=True gives it one that repeats its last frame."""
    raw = make_raw(tmp_path / "raw")  # 3-frame videos
    out = tmp_path / "prepared"
    prepare_msr_action(raw, out, workers=1, progress=False)
    short = out / "a05_s06_e01_sdepth.npz"
    frames = read_video(short)
    np.savez(short, points=np.concatenate(frames[:1]).astype(np.float32), frame_sizes=np.array([len(frames[0])]))
    test = MSRAction3D(out, "test", num_frames=2, num_points=16)
    assert test.short_videos == ["a05_s06_e01_sdepth.npz"] and len(test) == 19 * 2
    assert 4 not in {v for v, _ in test.index_map}  # the 1-frame video (index 4) has no clip
    padded = MSRAction3D(out, "test", num_frames=2, num_points=16, pad_short=True)
    assert len(padded) == 19 * 2 + 1 and padded.index_map[8] == (4, 0)
    only = {tuple(np.round(p, 4)) for p in (frames[0] / 300).tolist()}
    for t in range(2):  # both frames of the padded clip are drawn from the video's one frame
        assert {tuple(np.round(p, 4)) for p in padded[8]["points"][t].double().tolist()} <= only
    with pytest.raises(ValueError, match="shorter than num_frames=4: no clip"):
        MSRAction3D(out, "test", num_frames=4, num_points=16)


def test_resampling_rules():
    rng = np.random.default_rng(0)
    idx = resample_indices(10, 4, rng)
    assert len(set(idx.tolist())) == 4  # without replacement
    idx = resample_indices(3, 8, rng)
    counts = np.bincount(idx, minlength=3)
    assert len(idx) == 8 and counts.min() >= 2 and counts.max() <= 3  # every point twice, 2 of them thrice
    with pytest.raises(ValueError, match="empty frame"):
        resample_indices(0, 4, rng)


def test_check_finds_each_kind_of_damage(tmp_path, capsys):
    raw = make_raw(tmp_path / "raw")
    out = tmp_path / "prepared"
    prepare_msr_action(raw, out, workers=1, progress=False)
    (out / "a01_s01_e01_sdepth.npz").write_bytes(b"PK\x03\x04garbage")
    np.savez(out / "a02_s01_e01_sdepth.npz", wrong=np.zeros(3))
    np.savez(out / "a04_s01_e01_sdepth.npz", points=np.full((4, 3), np.nan, np.float32), frame_sizes=np.array([4]))
    np.savez(out / "a06_s01_e01_sdepth.npz", points=np.ones((4, 3), np.float32), frame_sizes=np.array([2, 0, 2]))
    np.savez(out / "a07_s01_e01_sdepth.npz", points=np.ones((4, 3), np.float32), frame_sizes=np.array([3]))
    np.savez(out / "a08_s01_e01_sdepth.npz", point_clouds=np.array([np.ones((2, 3)), np.ones((3, 3))], dtype=object))
    np.savez(out / "a21_s01_e01_sdepth.npz", points=np.ones((1, 3), np.float32), frame_sizes=np.array([1]))
    (out / "a09_s06_e01_sdepth.npz").unlink()
    problems = "\n".join(check_msr_action(out))
    assert "a01_s01_e01_sdepth.npz: " in problems and "unreadable" in problems
    assert "a02_s01_e01_sdepth.npz: " in problems and "neither points/frame_sizes nor point_clouds" in problems
    assert "a04_s01_e01_sdepth.npz: NaN or inf" in problems
    assert "a06_s01_e01_sdepth.npz: empty frame(s) [1]" in problems
    assert "a07_s01_e01_sdepth.npz: " in problems and "do not match frame_sizes" in problems
    assert "1 video(s) hold the original code's pickled point_clouds (e.g. a08_s01_e01_sdepth.npz)" in problems
    assert "a21_s01_e01_sdepth.npz: action 21 outside 1..20" in problems
    assert "the test split (subjects 6-10) has no video of action(s) [9]" in problems
    assert main(["data", "check", "msr_action", str(out)]) == 1
    assert "problem(s)" in capsys.readouterr().out
    # the original code's pickled form loads when allowed
    frames = read_video(out / "a08_s01_e01_sdepth.npz", allow_pickle=True)
    assert [f.shape for f in frames] == [(2, 3), (3, 3)]


def test_cli_prepare(tmp_path, capsys):
    raw = make_raw(tmp_path / "raw", subjects=(2,))
    assert main(["data", "prepare", "msr_action", "--raw", str(raw), "--out", str(tmp_path / "p"), "--workers", "1"]) == 0
    assert "20 written, 0 skipped, 0 failed" in capsys.readouterr().out


def test_check_accepts_the_original_codes_pickled_files(tmp_path, capsys):
    """preprocess_file.py saves ``point_clouds`` (a list of frames of different sizes, an object
    array): the loader reads it with allow_pickle; check says so once, and checks the
    contents with --allow-pickle."""
    rng = np.random.default_rng(0)
    for action in range(1, 21):
        for subject in (1, 6):
            clouds = np.empty(3, dtype=object)
            for t in range(3):
                clouds[t] = rng.uniform(1, 300, (40 + t, 3))
            np.savez_compressed(tmp_path / f"a{action:02d}_s{subject:02d}_e01_sdepth.npz", point_clouds=clouds)
    problems = check_msr_action(tmp_path)
    assert len(problems) == 1 and "40 video(s) hold the original code's pickled point_clouds" in problems[0]
    assert "data.params.allow_pickle=true" in problems[0]
    assert check_msr_action(tmp_path, allow_pickle=True) == []
    assert main(["data", "check", "msr_action", str(tmp_path), "--allow-pickle"]) == 0
    assert main(["data", "check", "msr_action", str(tmp_path)]) == 1
    assert main(["data", "check", "synthia", str(tmp_path), "--allow-pickle"]) == 2
    assert "--allow-pickle applies to msr_action and ntu only, not synthia" in capsys.readouterr().err
    ds = MSRAction3D(tmp_path, "train", num_frames=2, num_points=16, allow_pickle=True)
    assert len(ds) == 40 and ds[0]["points"].shape == (2, 16, 3)


def test_a_video_as_16_bit_pngs_prepares_as_its_bin(tmp_path, capsys):
    """Some mirrors give each video as a folder of 16-bit PNG depth maps: the same points as the
    .bin of the same depth; an 8-bit PNG (a picture of the depth) is refused by name."""
    Image = pytest.importorskip("PIL.Image")
    rng = np.random.default_rng(3)
    depth = (rng.integers(1500, 3000, (3, 6, 8)) * (rng.uniform(size=(3, 6, 8)) < 0.6)).astype(np.uint16)
    (tmp_path / "bin").mkdir()
    write_bin(tmp_path / "bin" / "a05_s02_e01_sdepth.bin", depth)
    png = tmp_path / "png" / "a05_s02_e01_sdepth"
    png.mkdir(parents=True)
    for t, d in enumerate(depth):
        Image.fromarray(d).save(png / f"depth_{t + 1:05d}.png")
    assert Image.open(png / "depth_00001.png").mode.startswith("I;16")
    a = prepare_msr_action(tmp_path / "bin", tmp_path / "out_bin", workers=1, progress=False)
    b = prepare_msr_action(tmp_path / "png", tmp_path / "out_png", workers=1, progress=False)
    assert len(a.written) == len(b.written) == 1
    va = read_video(tmp_path / "out_bin" / "a05_s02_e01_sdepth.npz")
    vb = read_video(tmp_path / "out_png" / "a05_s02_e01_sdepth.npz")
    assert len(va) == len(vb) == 3 and all(np.array_equal(x, y) for x, y in zip(va, vb))
    bad = tmp_path / "bad" / "a01_s01_e01"
    bad.mkdir(parents=True)
    Image.fromarray((depth[0] // 12).astype(np.uint8)).save(bad / "0001.png")
    s = prepare_msr_action(tmp_path / "bad", tmp_path / "out_bad", workers=1, progress=False)
    assert [n for n, _ in s.failed] == ["a01_s01_e01"] and "is a picture of the depth, not the depth" in s.failed[0][1]


def test_held_out_training_subjects_validate(tmp_path):
    """data.params.val_subjects: a validation split of some training subjects (refused where none
    is asked for, or where it is not among subjects 1-5, or is all of them)."""
    from meteornet.config import as_run_config, resolve_config
    from meteornet.data.registry import build_dataset, dataset_splits

    raw, out = tmp_path / "raw", tmp_path / "msr"
    make_raw(raw, subjects=(1, 5, 6))
    prepare_msr_action(raw, out, workers=1)

    def data(*over):
        return as_run_config(resolve_config(preset="msr-action-4f", overrides=[f"data.root={out}", *over])).data

    held = data("data.params.val_subjects=[5]")
    assert dataset_splits(held) == ("train", "val", "test") and dataset_splits(data()) == ("train", "test")
    subjects = {s: {parse_name(f.name)[1] for f in build_dataset(held, s, 2).files} for s in ("train", "val", "test")}
    assert subjects == {"train": {1}, "val": {5}, "test": {6}}
    with pytest.raises(ValueError, match=r"has no validation split .*val_subjects holds out"):
        build_dataset(data(), "val", 2)
    with pytest.raises(ValueError, match=r"val_subjects must be some of the training subjects \[1, 2, 3, 4, 5\]"):
        build_dataset(data("data.params.val_subjects=[6]"), "train", 2)
