import inspect
from pathlib import Path

import numpy as np
import pytest
import torch

from meteornet.data.registry import (
    Clips,
    DiskCache,
    EpochItems,
    build_dataset,
    list_datasets,
)
from meteornet.data.generated.synthetic_flow import FlowSceneConfig, SyntheticFlow
from meteornet.data.pipeline.transforms import Augment, sample_rng


def test_every_dataset_is_registered():
    assert {"synthetic_action", "synthetic_flow", "synthetic_seg"} <= set(list_datasets())
    with pytest.raises(ValueError, match="unknown dataset 'kitti_odometry'"):
        build_dataset({"name": "kitti_odometry"}, "train", 2)
    with pytest.raises(ValueError, match="data.train_size must be a positive integer"):
        build_dataset({"name": "synthetic_flow", "params": {}}, "train", 2)
    with pytest.raises(ValueError, match="data.params of synthetic_flow has no option"):
        build_dataset({"name": "synthetic_flow", "train_size": 2, "params": {"num_point": 3}}, "train", 2)


def test_last_frames_keep_the_same_reference_frame():
    cfg = {"name": "synthetic_flow", "train_size": 2, "params": {"num_frames": 4, "num_points": 64}, "cache": "none"}
    four, two = build_dataset(cfg, "train", 4)[1], build_dataset(cfg, "train", 2)[1]
    assert torch.equal(four["points"][2:], two["points"]) and torch.equal(four["flow"], two["flow"])
    assert torch.equal(four["backward_flow"][2:], two["backward_flow"]) and two["points"].shape[0] == 2
    with pytest.raises(ValueError, match="exceeds the generated sequences"):
        build_dataset(cfg, "train", 5)


def test_runs_of_fewer_frames_share_the_disk_cache_of_the_whole_sequences(tmp_path):
    cfg = {"name": "synthetic_flow", "train_size": 2, "params": {"num_frames": 4, "num_points": 64}, "cache": str(tmp_path)}
    four = build_dataset(cfg, "train", 4)
    first = four[1]
    (folder,) = list(tmp_path.iterdir())
    assert sorted(f.name for f in folder.glob("*.npz")) == ["0000001.npz"]
    two = build_dataset(cfg, "train", 2)
    assert list(tmp_path.iterdir()) == [folder]  # the same folder: nothing generated again
    item = two[1]
    assert torch.equal(item["points"], first["points"][2:]) and torch.equal(item["flow"], first["flow"])
    assert sorted(f.name for f in folder.glob("*.npz")) == ["0000001.npz"]
    assert torch.equal(build_dataset({**cfg, "cache": "memory"}, "train", 3)[1]["points"], first["points"][1:])


def test_clips_cover_every_window():
    seqs = [{"points": torch.arange(6 * 2 * 3).float().view(6, 2, 3) + 100 * s, "label": torch.tensor(s),
             "sequence_id": torch.tensor(s)} for s in range(3)]
    c = Clips(seqs, 4, stride=1)
    assert len(c) == 3 * 3 and c.index_map[:3] == [(0, 0), (0, 1), (0, 2)]
    item = c[4]
    assert torch.equal(item["points"], seqs[1]["points"][1:5]) and int(item["clip_start"]) == 1 and int(item["label"]) == 1
    assert len(Clips(seqs, 4, stride=2)) == 3 * 2
    short = Clips(seqs, 8, stride=1)  # shorter than the clip: one clip, last frame repeated
    assert len(short) == 3 and torch.equal(short[0]["points"][6:], seqs[0]["points"][5:].expand(2, -1, -1))
    with pytest.raises(IndexError):
        c[9]


def test_augment_carries_flow_exactly():
    ds = SyntheticFlow("train", 2, config=FlowSceneConfig(num_frames=3, num_points=200, noise=0.0))
    item = ds[0]
    aug = Augment(rotate_z=180, scale=(0.8, 1.2), flip_x=True)
    out = aug(item, sample_rng(0, 3, 0))
    A = torch.from_numpy(aug.matrix(sample_rng(0, 3, 0))).float()
    assert torch.allclose(out["points"], item["points"] @ A.T, atol=1e-5)
    # the next position of every reference point, augmented, is the augmented point plus the augmented flow
    nxt = item["points"][-2] + item["flow"]
    assert torch.allclose(out["points"][-2] + out["flow"], nxt @ A.T, atol=1e-4)
    assert torch.allclose(out["backward_flow"], item["backward_flow"] @ A.T, atol=1e-5)
    assert not torch.allclose(out["points"], item["points"])
    assert torch.equal(aug(item, sample_rng(0, 3, 0))["points"], out["points"])  # a function of (seed, epoch, index)
    assert not torch.equal(aug(item, sample_rng(0, 4, 0))["points"], out["points"])
    with pytest.raises(ValueError, match="augment.scale"):
        Augment(scale=(1.2, 0.8))
    with pytest.raises(ValueError, match="data.augment has no option"):
        Augment.from_config({"rotate": 3})


def test_epoch_items_augment_only_training_keys():
    ds = SyntheticFlow("train", 2, config=FlowSceneConfig(num_frames=2, num_points=50))
    e = EpochItems(ds, Augment(rotate_z=90), seed=1)
    assert torch.equal(e[0]["points"], ds[0]["points"])
    assert not torch.equal(e[(0, 0)]["points"], ds[0]["points"])
    assert torch.equal(e[(0, 2)]["points"], e[(0, 2)]["points"])


def test_disk_cache_writes_once_and_names_a_damaged_file(tmp_path):
    ds = SyntheticFlow("val", 3, config=FlowSceneConfig(num_frames=2, num_points=50))
    c = DiskCache(ds, tmp_path)
    first = c[1]
    files = sorted(c.folder.glob("*.npz"))
    assert [f.name for f in files] == ["0000001.npz"]
    again = DiskCache(ds, tmp_path)[1]
    assert all(torch.equal(first[k], again[k]) for k in first)
    other = DiskCache(SyntheticFlow("val", 3, seed=9, config=FlowSceneConfig(num_frames=2, num_points=50)), tmp_path)
    assert other.folder != c.folder
    files[0].write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(ValueError, match=r"cached sample .*0000001\.npz is damaged"):
        DiskCache(ds, tmp_path)[1]


def test_a_disk_cache_of_another_generator_version_is_not_read(tmp_path, monkeypatch):
    code = tmp_path / "generator.py"
    code.write_text("# version 1\n")
    ds = SyntheticFlow("val", 2, config=FlowSceneConfig(num_frames=2, num_points=50))
    import meteornet.data.generated.geometry as geometry

    assert ds.generator_files() == [Path(inspect.getfile(SyntheticFlow)), Path(geometry.__file__)]  # its helpers too
    monkeypatch.setattr(SyntheticFlow, "generator_files", lambda self: [code])
    first = DiskCache(ds, tmp_path / "cache")
    assert DiskCache(ds, tmp_path / "cache").folder == first.folder  # the same code: the same files
    code.write_text("# version 2\n")  # the generator changed: a new folder, the old items never read
    assert DiskCache(ds, tmp_path / "cache").folder != first.folder


def _real_datasets(tmp_path):
    """One small real-format dataset of each loader family that draws point subsets."""
    from meteornet.data.real.export import export_action_to_msr
    from meteornet.data.real.msr_action import MSRAction3D
    from meteornet.data.real.scene_flow_files import FlyingThings3DFlowNet3D, KITTIMultiFrame
    from meteornet.data.generated.synthetic_action import ActionConfig, SyntheticAction

    rng = np.random.default_rng(0)
    for i in range(2):
        p1 = rng.uniform(-3, 3, (300, 3)).astype(np.float32)
        np.savez(tmp_path / f"TRAIN_A_{i:04d}_left_0006-0.npz", points1=p1, points2=p1 + 0.1, color1=np.zeros_like(p1),
                 color2=np.zeros_like(p1), flow=np.full_like(p1, 0.1), valid_mask1=np.ones(300, bool))
        frames = {f"points{k}": rng.uniform(-3, 3, (300, 3)) for k in range(1, 5)}
        np.savez(tmp_path / f"{i:06d}.npz", **frames, flow=np.zeros((300, 3)), mask=np.ones(300, bool))
    export_action_to_msr(SyntheticAction("train", 14, config=ActionConfig(num_frames=4, num_points=200)), tmp_path / "msr",
                         "train")
    return [FlyingThings3DFlowNet3D(tmp_path, "train", num_points=64),
            KITTIMultiFrame(tmp_path, "train", num_frames=3, num_points=64, num_train=2),
            MSRAction3D(tmp_path / "msr", "train", num_frames=2, num_points=64)]


def test_real_datasets_draw_a_fresh_subset_every_training_epoch(tmp_path):
    """The originals draw new points on every read; here the training view draws per epoch,
    a function of (seed, epoch, sample), so resume stays exact; evaluation keeps one subset."""
    for ds in _real_datasets(tmp_path):
        e = EpochItems(ds, None, seed=0)
        fixed = ds[1]["points"]
        assert torch.equal(e[1]["points"], fixed)  # a plain index (evaluation): the fixed subset
        ep0, ep1 = e[(1, 0)]["points"], e[(1, 1)]["points"]
        assert not torch.equal(ep0, ep1) and not torch.equal(ep0, fixed), type(ds).__name__
        assert torch.equal(e[(1, 0)]["points"], ep0)  # the same epoch draws the same subset again
        assert torch.equal(ds.get_epoch(1, 1)["points"], ep1)
        held = EpochItems(ds, None, seed=0, resample="fixed")
        assert torch.equal(held[(1, 0)]["points"], fixed) and torch.equal(held[(1, 5)]["points"], fixed)
    with pytest.raises(ValueError, match="data.resample must be 'epoch' or 'fixed'"):
        EpochItems(ds, None, seed=0, resample="always")


def test_resample_option_is_checked():
    from meteornet.config import ConfigError, resolve_config

    assert resolve_config(preset="flow-synthetic-quick")["data"]["resample"] == "epoch"
    with pytest.raises(ConfigError, match="data.resample must be 'epoch'"):
        resolve_config(preset="flow-synthetic-quick", overrides=["data.resample=sometimes"])


def test_a_registered_dataset_gets_its_typed_data_section():
    from meteornet.config import DataConfig
    from meteornet.data import registry

    seen = []

    @registry.register_dataset("my_test_seg", "seg", splits=("train", "test"))
    def build(data, split, num_frames):
        seen.append(data)
        n = data.params["num_points"]
        return torch.utils.data.TensorDataset(torch.zeros(getattr(data, f"{split}_size"), num_frames, n, 3))

    try:
        ds = build_dataset({"name": "my_test_seg", "train_size": 3, "params": {"num_points": 5}}, "train", 2)
        assert len(ds) == 3 and ds[0][0].shape == (2, 5, 3)
        assert isinstance(seen[0], DataConfig) and seen[0].data_seed == 0 and seen[0].cache == "memory"
        assert registry.dataset_splits({"name": "my_test_seg"}) == ("train", "test")
        with pytest.raises(ValueError, match="unknown config key 'data.trian_size'"):
            build_dataset({"name": "my_test_seg", "trian_size": 3}, "train", 2)
    finally:
        for table in (registry.DATASETS, registry.DATASET_TASKS, registry.DATASET_SPLITS):
            table.pop("my_test_seg", None)


def test_prepare_and_check_are_named_by_the_table_and_resolve_to_their_modules():
    """The CLI's choices come from the table without importing a dataset; each name resolves to
    the function of the dataset's own module; an unknown name is refused with the choices."""
    from meteornet.data import registry
    from meteornet.data.real import flow_checks, flyingthings3d, kitti_flow, kitti_prepare, msr_action, ntu, synthia_prepare

    assert registry.PREPARE_NAMES == ("flyingthings3d", "kitti_flow", "kitti_seg", "msr_action", "ntu", "synthia")
    assert registry.CHECK_NAMES == ("flyingthings3d", "flyingthings3d_flownet3d", "hplflownet", "kitti_flownet3d",
                                    "kitti_meteornet", "kitti_seg", "msr_action", "ntu", "synthia")
    assert registry.preparer("ntu") is ntu.prepare_ntu and registry.checker("ntu") is ntu.check_ntu
    assert registry.preparer("synthia") is synthia_prepare.prepare_synthia
    assert registry.preparer("kitti_flow") is kitti_flow.prepare_kitti_flow
    assert registry.preparer("kitti_seg") is kitti_prepare.prepare_kitti_seg
    assert registry.checker("flyingthings3d") is flyingthings3d.check_flyingthings3d
    assert registry.checker("hplflownet") is flow_checks.check_hplflownet
    assert registry.checker("msr_action") is msr_action.check_msr_action
    with pytest.raises(ValueError, match="no prepare for dataset 'hplflownet'; available: flyingthings3d, kitti_flow"):
        registry.preparer("hplflownet")
    with pytest.raises(ValueError, match="no check for dataset 'kitti_flow'; available: flyingthings3d"):
        registry.checker("kitti_flow")
