import numpy as np
import pytest
import torch

from meteornet.data.registry import build_dataset
from meteornet.data.real.hplflownet import HPLFlowNetFolders
from meteornet.data.real.scene_flow_files import (
    FlyingThings3DFlowNet3D,
    KITTIFlowNet3D,
    KITTIMultiFrame,
)

rng = np.random.default_rng(0)


def pts(n, z=10.0):
    a = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    a[:, 2] += z
    return a


def test_flyingthings_flownet3d_flow_follows_its_points(tmp_path):
    for name in ("TRAIN_C_0000_left_0006-0", "TEST_A_0000_left_0006-0"):
        p1 = pts(300)
        np.savez(tmp_path / f"{name}.npz", points1=p1, points2=pts(280), color1=np.zeros_like(p1), color2=np.zeros((280, 3)),
                 flow=p1 * 0.01 + 1, valid_mask1=p1[:, 0] > 0)
    train = FlyingThings3DFlowNet3D(tmp_path, "train", num_points=128)
    assert len(train) == 1 and "FlowNet3D-style" in train.protocol
    item = train[0]
    assert item["points"].shape == (2, 128, 3) and item["flow"].shape == (128, 3)
    # the flow and mask of every sampled reference point are those of that point
    assert torch.allclose(item["flow"], item["points"][0] * 0.01 + 1, atol=1e-6)
    assert torch.equal(item["mask"], item["points"][0, :, 0] > 0)
    assert torch.equal(train[0]["points"], item["points"])  # deterministic


def _gen_kitti_flow_file(path, n=200, nan_rows=()):
    """A sample as gen_kitti_flow.py writes it: points1..points4 = raw frames f0..f0+3 (here z
    encodes the raw index: 10, 11, 12, 13), float64 rectified coordinates, ``flow`` of
    points1 towards points2, NaN where ``mask`` is False, savez_compressed."""
    frames = {}
    for k in range(1, 5):
        a = rng.uniform(-5, 5, (n + 10 * k, 3))
        a[:, 2] = 10 + (k - 1)
        frames[f"points{k}"] = a
    flow = np.tile([0.5, 0.0, 1.0], (n + 10, 1))
    flow[list(nan_rows)] = np.nan
    np.savez_compressed(path, **frames, flow=flow, mask=np.logical_not(np.isnan(flow[:, 0])))


def test_kitti_multi_frame_reads_the_released_files_in_reversed_time(tmp_path):
    for i in range(5):
        _gen_kitti_flow_file(tmp_path / f"{i:06d}.npz", nan_rows=range(0, 210, 3))
    train = KITTIMultiFrame(tmp_path, "train", num_frames=4, num_points=64, num_train=3)
    test = KITTIMultiFrame(tmp_path, "test", num_frames=3, num_points=64, num_train=3)
    assert len(train) == 3 and len(test) == 2 and test.files[0].name == "000003.npz"
    assert train.reference == "last" and "reversed time" in train.protocol
    it = train[1]
    # frames t-3 .. t = raw f0+3, f0+2, f0+1, f0 (z 13, 12, 11, 10): newest last, in reversed time
    assert [float(it["points"][t, 0, 2]) for t in range(4)] == [13.0, 12.0, 11.0, 10.0]
    # the flow is that of the last frame (f0, the scene-flow pair's first): towards t-1 = f0+1
    three, two = test[0]["points"], KITTIMultiFrame(tmp_path, "test", num_frames=2, num_points=64, num_train=3)[0]
    assert three[:, 0, 2].tolist() == [12.0, 11.0, 10.0] and two["points"][:, 0, 2].tolist() == [11.0, 10.0]
    # NaN where mask is False is the format: those rows are not scored and come out 0
    assert torch.isfinite(it["flow"]).all() and not it["mask"].all() and it["mask"].any()
    assert torch.equal(it["flow"][~it["mask"]], torch.zeros(int((~it["mask"]).sum()), 3))
    assert torch.allclose(it["flow"][it["mask"]], torch.tensor([0.5, 0.0, 1.0]).expand(int(it["mask"].sum()), 3))
    with pytest.raises(ValueError, match="num_frames must be 2..4"):
        KITTIMultiFrame(tmp_path, "train", num_frames=5)


def test_kitti_multi_frame_refuses_nan_flow_where_mask_is_true(tmp_path):
    _gen_kitti_flow_file(tmp_path / "000000.npz", nan_rows=[4, 7])
    with np.load(tmp_path / "000000.npz") as z:
        d = dict(z)
    d["mask"][7] = True  # ground truth claimed where the script wrote none
    np.savez_compressed(tmp_path / "000000.npz", **d)
    with pytest.raises(ValueError, match=r"000000\.npz: flow holds NaN or inf where mask is True \(1 rows, first row 7\)"):
        KITTIMultiFrame(tmp_path, "test", num_frames=2, num_points=64, num_train=0)[0]


def test_data_check_accepts_the_released_kitti_files(tmp_path):
    from meteornet.data.real.kitti_flow import check_kitti_meteornet

    for i in range(101):
        _gen_kitti_flow_file(tmp_path / f"{i:06d}.npz", n=20, nan_rows=[1, 2])
    assert check_kitti_meteornet(tmp_path) == []


def test_a_model_with_the_other_reference_frame_is_refused(tmp_path):
    from meteornet.engine.build import check_flow_reference
    from meteornet.models import create_model

    for i in range(2):
        _gen_kitti_flow_file(tmp_path / f"{i:06d}.npz", n=20)
    ds = KITTIMultiFrame(tmp_path, "test", num_frames=2, num_points=16, num_train=1)
    with pytest.raises(ValueError, match="set model.reference=last"):
        check_flow_reference(create_model("flownet3d", in_channels=0), ds)
    check_flow_reference(create_model("flownet3d", in_channels=0, reference="last"), ds)


def test_kitti_flownet3d_and_damage(tmp_path):
    p1 = pts(100)
    np.savez(tmp_path / "000000.npz", pos1=p1, pos2=pts(90), gt=np.zeros_like(p1))
    np.savez(tmp_path / "000001.npz", pos1=p1, pos2=pts(90), gt=np.zeros((5, 3), np.float32))
    np.savez(tmp_path / "000002.npz", pos1=p1, pos2=pts(90))
    ds = KITTIFlowNet3D(tmp_path, num_points=64)
    assert ds[0]["mask"].all()
    with pytest.raises(ValueError, match=r"000001\.npz: gt \(5, 3\) does not match pos1"):
        ds[1]
    with pytest.raises(ValueError, match=r"000002\.npz lacks key\(s\) gt"):
        ds[2]
    p = pts(10)
    p[3, 1] = np.nan
    np.savez(tmp_path / "000003.npz", pos1=p, pos2=pts(9), gt=np.zeros_like(p))
    with pytest.raises(ValueError, match=r"000003\.npz: pos1 holds NaN or inf"):
        KITTIFlowNet3D(tmp_path, num_points=64)[3]


def test_hplflownet_folders_depth_cut_and_flow(tmp_path):
    d = tmp_path / "train" / "0000001"
    d.mkdir(parents=True)
    p1 = pts(400, z=20.0)  # depth 15 .. 25 ... some points pushed beyond 35
    p1[:50, 2] = 40.0
    p2 = p1 + np.array([0.1, -0.2, 0.3], np.float32)
    np.save(d / "pc1.npy", p1)
    np.save(d / "pc2.npy", p2)
    (tmp_path / "val").mkdir()
    ds = HPLFlowNetFolders(tmp_path / "train", num_points=256)
    frames, flow, _ = ds.read(0)
    assert len(frames[0]) == 350 and np.allclose(flow, [0.1, -0.2, 0.3], atol=1e-5)
    assert "HPLFlowNet-style" in ds.protocol
    cfg = {"name": "hplflownet", "root": str(tmp_path), "params": {"num_points": 128}}
    assert len(build_dataset(cfg, "train", 2)) == 1
    with pytest.raises(ValueError, match="num_frames must be 2"):
        build_dataset(cfg, "train", 3)
    np.save(d / "pc2.npy", p2[:10])
    with pytest.raises(ValueError, match="must correspond point by point"):
        ds.read(0)


def test_flyingthings_flownet3d_colour_features_follow_their_points(tmp_path):
    """The files hold colour in 0..255 and FlowNet3D's loader divides by 255: so does ours."""
    p1, p2 = pts(200), pts(150)
    np.savez(tmp_path / "TRAIN_C_0000_left_0006-0.npz", points1=p1, points2=p2, color1=(p1 % 1 * 255).astype(np.float32),
             color2=(p2 % 1 * 255).astype(np.float32), flow=np.zeros_like(p1), valid_mask1=np.ones(200, bool))
    item = FlyingThings3DFlowNet3D(tmp_path, "train", num_points=64, color=True)[0]
    assert item["features"].shape == (2, 64, 3)
    torch.testing.assert_close(item["features"], item["points"] % 1, atol=1e-5, rtol=0)
    assert "features" not in FlyingThings3DFlowNet3D(tmp_path, "train", num_points=64)[0]
    np.savez(tmp_path / "TRAIN_C_0000_left_0006-0.npz", points1=p1, points2=p2, color1=np.zeros((5, 3)),
             color2=np.zeros((150, 3)), flow=np.zeros_like(p1), valid_mask1=np.ones(200, bool))
    with pytest.raises(ValueError, match="color1 has shape"):
        FlyingThings3DFlowNet3D(tmp_path, "train", num_points=64, color=True)[0]


def test_flyingthings_known_bad_file_is_left_out_by_name(tmp_path):
    for name in ("TRAIN_C_0139_left_0006-0", "TRAIN_C_0140_left_0006-0"):
        p1 = pts(50)
        if name.endswith("0140_left_0006-0"):
            p1[3] = np.nan  # the release's one file with NaN values
        np.savez(tmp_path / f"{name}.npz", points1=p1, points2=pts(50), color1=np.zeros_like(p1), color2=np.zeros((50, 3)),
                 flow=np.zeros_like(p1), valid_mask1=np.ones(50, bool))
    with pytest.warns(UserWarning, match="leaving out TRAIN_C_0140_left_0006-0.npz: the known bad file"):
        ds = FlyingThings3DFlowNet3D(tmp_path, "train", num_points=32)
    assert [f.stem for f in ds.files] == ["TRAIN_C_0139_left_0006-0"] and torch.isfinite(ds[0]["points"]).all()
    kept = FlyingThings3DFlowNet3D(tmp_path, "train", num_points=32, skip_known_bad=False)
    with pytest.raises(ValueError, match="TRAIN_C_0140_left_0006-0.npz: points1 holds NaN or inf"):
        kept[1]


def test_flyingthings_evaluation_takes_the_first_points_as_flownet3d(tmp_path):
    p1, p2 = pts(100), pts(90)
    np.savez(tmp_path / "TEST_A_0000_left_0006-0.npz", points1=p1, points2=p2, color1=np.zeros_like(p1),
             color2=np.zeros((90, 3)), flow=p1 * 0.5, valid_mask1=np.ones(100, bool))
    ds = FlyingThings3DFlowNet3D(tmp_path, "test", num_points=32)
    item = ds[0]  # FlowNet3D's test rule: pos1[:npoints], pos2[:npoints]
    assert torch.equal(item["points"][0], torch.from_numpy(p1[:32])) and torch.equal(item["points"][1], torch.from_numpy(p2[:32]))
    assert torch.allclose(item["flow"], torch.from_numpy(p1[:32] * 0.5))
    rand = FlyingThings3DFlowNet3D(tmp_path, "test", num_points=32, eval_sampling="random")[0]
    assert not torch.equal(rand["points"][0], item["points"][0])
    assert not torch.equal(ds.get_epoch(0, 0)["points"][0], item["points"][0])  # training draws anew
    with pytest.raises(ValueError, match="eval_sampling must be 'first'"):
        FlyingThings3DFlowNet3D(tmp_path, "test", eval_sampling="last")
