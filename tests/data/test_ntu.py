"""NTU RGB+D: prepare from 16-bit masked depth PNGs in the dataset's layout, the released
back-projection (read as matplotlib reads the PNGs), the splits, the clips, check, errors."""

import numpy as np
import pytest
import torch

from meteornet.data.real import ntu

Image = pytest.importorskip("PIL.Image")

VIDEOS = {  # name: frames
    "S001C001P001R001A001": 9,   # performer 1 (cross-subject train), camera 1 (cross-view test), setup 1 (odd)
    "S002C002P003R002A002": 7,   # performer 3 (test), camera 2 (cross-view train), setup 2 (even)
    "S018C003P045R001A061": 8,   # NTU 120 only (setup 18, action 61); performer 45: train in 120
}


def depth_map(rng, person_at):
    d = np.zeros((424, 512), np.uint16)
    r0, c0 = person_at
    d[r0:r0 + 40, c0:c0 + 20] = rng.integers(1500, 3500, size=(40, 20))  # a masked person, millimetres
    return d


@pytest.fixture
def raw(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "nturgb+d_depth_masked"
    for name, T in VIDEOS.items():
        (root / name).mkdir(parents=True)
        for t in range(T):  # 1-based as the dataset numbers its frames
            Image.fromarray(depth_map(rng, (100 + 5 * t, 200 + 3 * t))).save(root / name / f"MDepth-{t + 1:08d}.png")
    return tmp_path


def released_points(png):
    """scripts/depth2point4ntu.py read with matplotlib's imread (16-bit -> value / 65535), then the
    released loader's * 100 (datasets/ntu60.py)."""
    img = pytest.importorskip("matplotlib.image").imread(png)
    xx, yy = np.meshgrid(np.arange(512), np.arange(424))
    z = img[img > 0]
    x = (xx[img > 0] - 256) / 280 * z
    y = (yy[img > 0] - 212) / 280 * z
    return np.stack([x, y, z], -1) * 100


def test_prepare_gives_the_released_points(raw, tmp_path):
    out = tmp_path / "prepared"
    s = ntu.prepare_ntu(raw, out, workers=1)
    assert not s.failed
    frames = ntu.read_ntu_video(out / "S001C001P001R001A001.npz")
    assert len(frames) == 9
    want = released_points(raw / "nturgb+d_depth_masked" / "S001C001P001R001A001" / "MDepth-00000003.png")
    np.testing.assert_allclose(frames[2], want, rtol=1e-6, atol=1e-6)
    assert 2.2 < frames[2][:, 2].mean() < 3.9  # 1.5-3.5 m at 100 / 65535 per millimetre
    assert ntu.check_ntu(out) == []


def test_splits_of_both_versions():
    assert ntu.in_train("S001C001P001R001A001", "cross-subject", 60)
    assert not ntu.in_train("S002C002P003R002A002", "cross-subject", 60)
    assert not ntu.in_train("S001C001P001R001A001", "cross-view", 60) and ntu.in_train("S002C002P003R002A002", "cross-view", 60)
    assert ntu.in_train("S018C003P045R001A061", "cross-subject", 120) and not ntu.in_train("S018C003P045R001A061", "cross-subject", 60)
    assert ntu.in_train("S002C002P003R002A002", "cross-setup", 120) and not ntu.in_train("S001C001P001R001A001", "cross-setup", 120)
    assert len(ntu.CS_60) == 20 and len(ntu.CS_120) == 53
    with pytest.raises(ValueError, match="NTU RGB\\+D 60 has the protocols .* not 'cross-setup'"):
        ntu.in_train("S001C001P001R001A001", "cross-setup", 60)


def test_clips_follow_the_released_loader(raw, tmp_path):
    out = tmp_path / "prepared"
    ntu.prepare_ntu(raw, out, workers=1)
    train = ntu.NTURGBD(out, "train", num_frames=3, version=60, step=2, num_points=128)
    # one video (performer 1; action 61 is not in NTU 60); starts 0, 2, 4 (range(0, 9 - 2 * 2, 2))
    assert [t for _, t in train.index_map] == [0, 2, 4]
    item = train[1]
    assert item["points"].shape == (3, 128, 3) and int(item["label"]) == 0 and int(item["clip_start"]) == 2
    frames = ntu.read_ntu_video(out / "S001C001P001R001A001.npz")
    for i, f in enumerate((2, 4, 6)):  # frames step apart, each a subset of its frame's points
        rows = {tuple(r) for r in np.round(frames[f], 5)}
        assert all(tuple(r) in rows for r in np.round(item["points"][i].numpy(), 5))
    assert torch.equal(train.get_epoch(1, None)["points"], item["points"])
    assert not torch.equal(train.get_epoch(1, 3)["points"], item["points"])  # a fresh subset per epoch
    windows = ntu.NTURGBD(out, "train", num_frames=3, version=60, step=2, clip_step=1, num_points=64)
    assert [t for _, t in windows.index_map] == [0, 1, 2, 3, 4]
    test120 = ntu.NTURGBD(out, "test", num_frames=3, version=120, protocol="cross-setup", num_points=64)
    assert [f.stem for f in test120.files] == ["S001C001P001R001A001"]


def test_bad_input_is_named(raw, tmp_path):
    bad = raw / "nturgb+d_depth_masked" / "S001C001P001R001A001" / "MDepth-00000002.png"
    Image.fromarray(np.zeros((424, 512), np.uint8)).save(bad)
    with pytest.raises(ValueError, match=r"MDepth-00000002.png: a L PNG; NTU RGB\+D masked depth maps are 16-bit"):
        ntu.read_depth_folder(bad.parent)
    Image.fromarray(np.zeros((240, 320), np.uint16)).save(bad)
    with pytest.raises(ValueError, match="320 x 240, NTU RGB\\+D depth maps are 512 x 424"):
        ntu.read_depth_folder(bad.parent)
    with pytest.raises(ValueError, match="not an NTU RGB\\+D video name"):
        ntu.parse_name("A001_S001")
    out = tmp_path / "p"
    out.mkdir()
    np.savez(out / "S001C001P001R001A001.npz", data=np.array([np.zeros((2, 3))], dtype=object), allow_pickle=True)
    assert "allow_pickle=True" in ntu.check_ntu(out)[0]
    with pytest.raises(ValueError, match="no prepared NTU RGB\\+D 60 videos of the cross-subject test split"):
        ntu.NTURGBD(out, "test", num_frames=2, allow_pickle=True)


def test_held_out_performers_validate(raw, tmp_path):
    """data.params.val_subjects: training performers held out as the validation split (the default
    validation protocol of the comparison); the test split is untouched."""
    from meteornet.config import as_run_config, resolve_config
    from meteornet.data.registry import build_dataset, dataset_splits

    out = tmp_path / "prepared"
    ntu.prepare_ntu(raw, out, workers=1)
    kw = dict(num_frames=3, version=120, num_points=32)
    train = ntu.NTURGBD(out, "train", val_subjects=(45,), **kw)
    val = ntu.NTURGBD(out, "val", val_subjects=(45,), **kw)
    assert [f.stem for f in train.files] == ["S001C001P001R001A001"] and [f.stem for f in val.files] == ["S018C003P045R001A061"]
    assert [f.stem for f in ntu.NTURGBD(out, "test", val_subjects=(45,), **kw).files] == ["S002C002P003R002A002"]
    with pytest.raises(ValueError, match="no validation split unless val_subjects"):
        ntu.NTURGBD(out, "val", **kw)
    cfg = resolve_config(preset="ntu120-xsub-pstnet", overrides=[f"data.root={out}", "data.params.val_subjects=[45]",
                                                                  "data.params.num_points=32", "num_frames=3"])
    rc = as_run_config(cfg)
    assert dataset_splits(rc.data) == ("train", "val", "test") and len(build_dataset(rc.data, "val", 3)) == len(val)
    assert dataset_splits(as_run_config(resolve_config(preset="ntu120-xsub-pstnet")).data) == ("train", "test")
