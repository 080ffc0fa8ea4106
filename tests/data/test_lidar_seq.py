"""The generated LiDAR datasets: shapes, determinism, the coordinate conventions (ego motion
removed or kept) and the flows against the scene's own motion."""

import numpy as np
import pytest
import torch

pytest.importorskip("trimesh")

from meteornet.data.generated.lidar_seq import CLASSES, LidarSceneConfig, LidarSequences, make_lidar_sequence  # noqa: E402
from meteornet.data.generated.lidar_sim import street  # noqa: E402
from meteornet.data.registry import build_dataset, class_names  # noqa: E402

SMALL = dict(sensor="vlp16", num_points=1024, slices=4)
STATIC = [CLASSES.index(c) for c in ("building", "road", "sidewalk", "fence", "vegetation", "pole", "traffic_sign",
                                     "lanemarking", "traffic_light")]


def test_lidar_seg_items_are_deterministic_and_static_things_stand_still():
    cfg = LidarSceneConfig(num_frames=3, **SMALL)
    a, b = make_lidar_sequence(11, cfg), make_lidar_sequence(11, cfg)
    assert a.keys() == b.keys() == {"points", "features", "labels", "instance", "backward_flow"}
    for k in a:
        assert torch.equal(a[k], b[k])
    assert a["points"].shape == (3, 1024, 3) and a["features"].shape == (3, 1024, 1) and a["labels"].shape == (3, 1024)
    assert a["labels"].dtype == torch.int64 and 0 <= a["labels"].min() and a["labels"].max() < 12
    rng = torch.hypot(a["points"][..., 0], a["points"][..., 1]).amax(dim=1)  # cropped in each frame's own sensor frame
    assert rng[-1] <= 35.0 + 0.1 and (rng[:-1] <= 35.0 + 2 * 1.5 + 0.1).all()
    assert (a["features"] >= 0).all() and (a["features"] <= 1).all()
    static = torch.isin(a["labels"], torch.tensor(STATIC))
    # ego motion removed: static things have no backward flow; every frame in the newest's coordinates
    assert a["backward_flow"][static].abs().max() < 1e-4
    # ego motion kept: a static point moved back by the ego's own displacement in one revolution
    keep = make_lidar_sequence(11, LidarSceneConfig(num_frames=3, ego_motion="keep", **SMALL))
    speed = street(np.random.default_rng(11)).ego_speed
    bf = keep["backward_flow"][torch.isin(keep["labels"], torch.tensor(STATIC))]
    np.testing.assert_allclose(bf[:, 0].numpy(), speed * 0.1, atol=1e-3)  # 10 Hz, heading +x, no yaw
    np.testing.assert_allclose(bf[:, 1:].numpy(), 0.0, atol=1e-3)
    with pytest.raises(ValueError, match="ego_motion must be 'remove' or 'keep'"):
        make_lidar_sequence(1, LidarSceneConfig(ego_motion="world", **SMALL))


def test_lidar_flow_items_separate_ego_motion_from_object_motion():
    it = make_lidar_sequence(5, LidarSceneConfig(num_frames=3, **SMALL), task="flow")
    assert it.keys() == {"points", "features", "flow", "mask", "ego_flow", "moving", "backward_flow"}
    assert it["flow"].shape == (1024, 3) and it["mask"].dtype == torch.bool and it["moving"].dtype == torch.bool
    own = it["flow"] - it["ego_flow"]
    static = ~it["moving"]
    assert static.any() and own[static].abs().max() < 1e-4  # static: exactly the ego motion's flow
    speed = street(np.random.default_rng(5)).ego_speed
    np.testing.assert_allclose(it["ego_flow"][static, 0].numpy(), -speed * 0.1, atol=1e-3)
    # chained grouping's backward flow, into the previous frame's own coordinates: the reverse of
    # the target's convention, so a static point of the reference frame moves back by +v dt
    assert it["backward_flow"].shape == (3, 1024, 3)
    np.testing.assert_allclose(it["backward_flow"][1][static, 0].numpy(), speed * 0.1, atol=1e-3)
    if it["moving"].any():  # pedestrians 0.9-1.7 m/s, cyclists 3-7, cars up to 17: 0.09 to 1.7 m per revolution
        step = own[it["moving"]].norm(dim=-1)
        assert step.min() > 0.05 and step.max() < 1.8


def test_lidar_datasets_in_the_registry():
    assert class_names("lidar_seg") == CLASSES and len(CLASSES) == 12
    ds = build_dataset({"name": "lidar_seg", "train_size": 2, "val_size": 1, "test_size": 1, "cache": "none",
                        "params": {"num_frames": 3, **SMALL}}, "val", 2)
    item = ds[0]
    assert item["points"].shape == (2, 1024, 3) and int(item["sequence_id"]) == 0
    full = LidarSequences("val", 1, 0, LidarSceneConfig(num_frames=3, **SMALL))[0]
    assert torch.equal(item["points"], full["points"][1:])  # the last frames of the same sweeps
    with pytest.raises(ValueError, match="unknown LiDAR sensor 'hdl65'"):
        LidarSequences("train", 1, 0, LidarSceneConfig(sensor="hdl65"))
    with pytest.raises(ValueError, match="lidar_flow needs num_frames >= 2"):
        LidarSequences("train", 1, 0, LidarSceneConfig(num_frames=1), task="flow")
    with pytest.raises(ValueError, match="lidar_flow needs num_frames >= 2"):
        make_lidar_sequence(0, LidarSceneConfig(num_frames=1, **SMALL), task="flow")
    with pytest.raises(ValueError, match="task must be 'seg' or 'flow'"):
        make_lidar_sequence(0, LidarSceneConfig(num_frames=2, **SMALL), task="depth")


def test_ground_removal_keeps_the_returns_off_the_road():
    from meteornet.data.generated.lidar_seq import GROUND_CUT

    cfg = LidarSceneConfig(num_frames=3, ground="remove", **SMALL)
    it = make_lidar_sequence(5, cfg, task="flow")
    height = street(np.random.default_rng(5)).sensor_height
    assert (it["points"][..., 2] >= GROUND_CUT - height - 1e-5).all()  # every frame, in its own sensor frame
    whole = make_lidar_sequence(5, LidarSceneConfig(num_frames=3, **SMALL), task="flow")
    assert (whole["points"][..., 2] < GROUND_CUT - height).float().mean() > 0.3  # the road is most of a sweep
    assert it["moving"].float().mean() > whole["moving"].float().mean()  # what is left moves more often
    own = it["flow"] - it["ego_flow"]
    assert own[~it["moving"]].abs().max() < 1e-4  # the ground truth as before
    with pytest.raises(ValueError, match="ground must be 'remove' or 'keep'"):
        LidarSequences("train", 1, 0, LidarSceneConfig(ground="cut"), task="flow")


def test_ego_shift_makes_a_drive_at_another_speed():
    from meteornet.data.pipeline.transforms import Augment

    def item(speed):  # one street, driven at exactly this speed
        return make_lidar_sequence(3, LidarSceneConfig(num_frames=3, ego_speed=(speed, speed), noise=False, **SMALL), "flow")

    base, faster = item(8.0), item(9.0)  # 1 m/s more: 0.1 m further per revolution
    aug = Augment(ego_shift=0.3)
    rng = np.random.default_rng(0)
    delta = np.random.default_rng(0).uniform(-0.3, 0.3)
    out = aug(base, rng)
    # frames move against their step from the reference (T-2); the flow by -delta, backward flows by +delta
    shift = torch.tensor([1.0, 0.0, -1.0], dtype=torch.float64)[:, None] * delta
    np.testing.assert_allclose(out["points"][..., 0].double(), base["points"][..., 0].double() + shift, atol=1e-5)
    np.testing.assert_allclose(out["points"][..., 1:], base["points"][..., 1:], atol=0)
    np.testing.assert_allclose(out["flow"][:, 0].double(), base["flow"][:, 0].double() - delta, atol=1e-5)
    np.testing.assert_allclose(out["backward_flow"][..., 0].double(), base["backward_flow"][..., 0].double() + delta, atol=1e-5)
    np.testing.assert_allclose(out["ego_flow"][:, 0].double(), base["ego_flow"][:, 0].double() - delta, atol=1e-5)
    # static things now move as in a drive delta / 0.1 s faster: the 9 m/s drive's static flow is 0.1 m
    # further back than the 8 m/s one's, the augmented one delta further back
    want = faster["flow"][~faster["moving"], 0].double().mean() + 0.1 - delta
    np.testing.assert_allclose(out["flow"][~base["moving"], 0].double(), want, atol=1e-3)
    with pytest.raises(ValueError, match="ego_shift needs scene-flow items"):
        aug({"points": base["points"]}, rng)
    with pytest.raises(ValueError, match="ego_shift must be >= 0"):
        Augment(ego_shift=-1)


def test_a_pool_of_returns_is_read_as_a_fixed_subset_in_evaluation_and_a_fresh_one_per_epoch():
    from meteornet.data.pipeline.wrappers import EpochItems, PointSubsets

    small = {**SMALL, "num_points": 256}
    data = {"name": "lidar_flow", "train_size": 1, "val_size": 2, "test_size": 1, "cache": "memory",
            "params": {"num_frames": 3, "pool": 1024, **small}}
    ds = build_dataset(data, "val", 3)
    assert isinstance(ds, PointSubsets)
    pool = LidarSequences("val", 2, 0, LidarSceneConfig(num_frames=3, pool=1024, **small), task="flow")[1]
    assert pool["points"].shape == (3, 1024, 3)  # the item keeps the pool
    a = ds[1]
    assert a.keys() == pool.keys() | {"sequence_id"} and a["points"].shape == (3, 256, 3) and a["flow"].shape == (256, 3)
    for k in a:
        assert torch.equal(a[k], ds[1][k])  # evaluation: the same subset on every read
    for t in range(3):  # distinct returns of the same frame of the pool, their per-point keys with them
        d, j = torch.cdist(a["points"][t].double(), pool["points"][t].double()).min(dim=1)
        assert d.max() == 0 and len(j.unique()) == 256
        for k in ("features", "backward_flow"):
            assert torch.equal(a[k][t], pool[k][t][j])
        if t == 1:  # frame T-2: the flow's reference
            for k in ("flow", "ego_flow", "mask", "moving"):
                assert torch.equal(a[k], pool[k][j])
    e0, e1 = ds.get_epoch(1, 0), ds.get_epoch(1, 1)
    assert torch.equal(e0["points"], ds.get_epoch(1, 0)["points"])  # an epoch's draw is reproducible
    assert not torch.equal(e0["points"], e1["points"]) and not torch.equal(e0["points"], a["points"])
    train_view = EpochItems(ds, None, seed=0)  # the trainer's view reads a fresh subset per epoch
    assert torch.equal(train_view[(1, 1)]["points"], e1["points"]) and torch.equal(train_view[1]["points"], a["points"])
    two = build_dataset(data, "val", 2)  # a run of fewer frames: the same subsets of the frames it shares
    assert torch.equal(two[1]["points"], a["points"][1:]) and torch.equal(two[1]["flow"], a["flow"])
    assert not isinstance(build_dataset({**data, "params": {"num_frames": 3, **small}}, "val", 3), PointSubsets)
    more = LidarSequences("val", 2, 0, LidarSceneConfig(num_frames=3, pool=1024, **{**small, "num_points": 512}), task="flow")
    assert more.describe() == LidarSequences("val", 2, 0, LidarSceneConfig(num_frames=3, pool=1024, **small),
                                             task="flow").describe()  # one cached pool for any points read of it
    with pytest.raises(ValueError, match=r"pool \(200\) must be 0 or at least num_points \(256\)"):
        build_dataset({**data, "params": {"num_frames": 3, "pool": 200, **small}}, "val", 3)


def test_features_drop_reads_xyz_only_in_evaluation_and_in_every_epoch():
    """``data.features: drop``: the items without their intensity, on a plain read and on a
    training epoch's draw (EpochItems reads ``get_epoch``), everything else the same; a value it
    does not know is refused by name (the next test trains a network of xyz only on them)."""
    from meteornet.config import ConfigError, resolve_config
    from meteornet.data.pipeline.wrappers import EpochItems, NoFeatures

    small = {**SMALL, "num_points": 256}
    data = {"name": "lidar_flow", "train_size": 1, "val_size": 1, "test_size": 1, "cache": "memory",
            "params": {"num_frames": 2, "pool": 512, **small}}
    kept, dropped = build_dataset(data, "val", 2), build_dataset({**data, "features": "drop"}, "val", 2)
    assert isinstance(dropped, NoFeatures) and kept[0]["features"].shape == (2, 256, 1)
    assert dropped[0].keys() == kept[0].keys() - {"features"}
    for k in dropped[0]:
        assert torch.equal(dropped[0][k], kept[0][k])
    view = EpochItems(dropped, None, seed=0)
    assert "features" not in view[(0, 3)] and torch.equal(view[(0, 3)]["points"], kept.get_epoch(0, 3)["points"])
    with pytest.raises(ConfigError, match="data.features"):
        resolve_config(preset="lidar-flow-av2-2f", overrides=["data.features=none"])


@pytest.mark.slow
def test_a_network_of_xyz_only_trains_on_lidar_items_with_their_features_dropped(tmp_path):
    from meteornet.config import resolve_config
    from meteornet.engine.trainer import fit

    over = ["data.train_size=2", "data.val_size=1", "data.test_size=1", "data.params.num_points=64",
            "data.params.pool=128", "data.params.sensor=vlp16", "data.params.slices=4", "model.npoints=[32,16,8,4]",
            "train.epochs=1", "train.batch_size=2", "log.progress=never", "log.tensorboard=false", f"out_dir={tmp_path}"]
    res = fit(resolve_config(preset="lidar-flow-av2-2f", overrides=over))
    assert res["steps"] == 1 and np.isfinite(res["metrics"]["epe"])
