import numpy as np
import torch

from meteornet.data.real.export import export_action_to_msr, export_flow
from meteornet.data.real.msr_action import MSRAction3D, check_msr_action
from meteornet.data.real.scene_flow_files import FlyingThings3DFlowNet3D, KITTIMultiFrame
from meteornet.data.generated.synthetic_action import ActionConfig, SyntheticAction
from meteornet.data.generated.synthetic_flow import FlowSceneConfig, SyntheticFlow


def test_synthetic_action_through_the_msr_loader(tmp_path):
    cfg = ActionConfig(num_frames=5, num_points=40)
    train, test = SyntheticAction("train", 28, config=cfg), SyntheticAction("test", 28, config=cfg)
    export_action_to_msr(train, tmp_path, "train")
    export_action_to_msr(test, tmp_path, "test")
    problems = check_msr_action(tmp_path)
    assert len(problems) == 2 and all("has no video of action(s) [15, 16, 17, 18, 19, 20]" in p for p in problems)  # 14 actions
    ds = MSRAction3D(tmp_path, "test", num_frames=5, num_points=40)
    assert len(ds) == 28
    src = next(i for i in range(28) if int(test[i]["label"]) == 0)  # the first test sequence of action 1
    k = next(i for i, f in enumerate(ds.files) if f.name == f"a01_s{6 + src % 5:02d}_e01_sdepth.npz")
    got = ds[k]["points"].reshape(-1, 3)
    p = test[src]["points"].reshape(-1, 3)
    want = torch.stack([p[:, 0], -p[:, 2], p[:, 1]], 1)  # in the depth camera's axes
    # the same points (the loader draws all 40 without replacement: a permutation per frame)
    assert torch.allclose(torch.sort(got, 0).values, torch.sort(want, 0).values, atol=1e-5)
    assert int(ds[k]["label"]) == 0


def test_synthetic_flow_through_the_real_flow_loaders(tmp_path):
    four = SyntheticFlow("train", 3, config=FlowSceneConfig(num_frames=4, num_points=64))
    export_flow(four, tmp_path / "kitti", "train")
    with np.load(tmp_path / "kitti" / "000001.npz") as z:  # gen_kitti_flow.py's layout: NaN where mask is False
        assert np.isnan(z["flow"][~z["mask"]]).all() and np.isfinite(z["flow"][z["mask"]]).all()
    ds = KITTIMultiFrame(tmp_path / "kitti", "train", num_frames=4, num_points=64, num_train=3)
    item, src = ds[1], four[1]
    # the loader's reversed reading gives back the generated frames in their own order
    assert torch.allclose(torch.sort(item["points"], 1).values, torch.sort(src["points"], 1).values)
    # the target is the last frame's exact motion back to frame 2, following its points
    half = four.config.extent / 2
    order_src = {tuple(p): (tuple(f), bool((p_ + f_)[:2].abs().max() < half))
                 for p, f, p_, f_ in zip(src["points"][3].tolist(), src["backward_flow"][3].tolist(), src["points"][3],
                                         src["backward_flow"][3])}
    for p, f, m in zip(item["points"][3].tolist(), item["flow"].tolist(), item["mask"].tolist()):
        want_f, want_m = order_src[tuple(p)]
        assert want_m == m and (tuple(f) == want_f if m else f == [0.0, 0.0, 0.0])
    two = SyntheticFlow("test", 2, config=FlowSceneConfig(num_frames=2, num_points=64))
    export_flow(two, tmp_path / "ft3d", "test")
    ft = FlyingThings3DFlowNet3D(tmp_path / "ft3d", "test", num_points=64)
    assert len(ft) == 2 and np.isfinite(ft[0]["flow"].numpy()).all()


def test_cli_export_then_train_on_the_msr_loader(tmp_path):
    from meteornet.cli import main

    for split in ("train", "test"):
        assert main(["data", "export", "synthetic_action", "--out", str(tmp_path / "msr"), "--split", split, "--size", "14",
                     "--frames", "3", "--points", "32"]) == 0
    assert main(["data", "export", "synthetic_flow", "--out", str(tmp_path / "kitti"), "--size", "2", "--frames", "4",
                 "--points", "32"]) == 0
    assert len(list((tmp_path / "kitti").glob("*.npz"))) == 2
    rc = main(["train", "--preset", "msr-action-4f", "--out", str(tmp_path / "run"), f"data.root={tmp_path / 'msr'}",
               "num_frames=2", "data.params.num_points=32", "model.num_classes=20", "model.npoints=[32,16,8]",
               "model.mlps=[[8,8],[8,16],[16,16],[16,32]]", "train.epochs=1", "train.batch_size=4",
               "log.progress=never", "log.tensorboard=false"])
    assert rc == 0


def test_check_released_flow_formats_and_train_on_kitti_multiframe(tmp_path, capsys):
    import numpy as np

    from meteornet.cli import main
    from meteornet.data.real.flow_checks import check_flyingthings3d_flownet3d, check_hplflownet
    from meteornet.data.real.kitti_flow import check_kitti_meteornet

    ft = tmp_path / "ft3d"
    for split in ("train", "test"):
        assert main(["data", "export", "synthetic_flow", "--out", str(ft), "--split", split, "--size", "2", "--frames", "2",
                     "--points", "32"]) == 0
    assert check_flyingthings3d_flownet3d(ft) == []
    victim = sorted(ft.glob("TEST*.npz"))[0]
    with np.load(victim) as z:
        d = dict(z)
    np.savez(victim, **{**d, "flow": d["flow"][:5]})
    assert any("do not match points1" in p and victim.name in p for p in check_flyingthings3d_flownet3d(ft))
    assert main(["data", "check", "flyingthings3d_flownet3d", str(ft)]) == 1

    kitti = tmp_path / "kitti"
    assert main(["data", "export", "synthetic_flow", "--out", str(kitti), "--size", "3", "--frames", "4", "--points", "32"]) == 0
    assert check_kitti_meteornet(kitti) == [f"{kitti}: 3 samples; the paper's split trains on the first 100 and tests on the rest"]
    capsys.readouterr()
    rc = main(["train", "--preset", "flow-kitti-meteornet-3f-direct", "--out", str(tmp_path / "run"), f"data.root={kitti}",
               "data.params.num_train=2", "data.params.num_points=32", "model.npoints=[16,8,4,2]", "train.epochs=1",
               "train.batch_size=2", "log.progress=never", "log.tensorboard=false"])
    assert rc == 0 and "MeteorNet multi-frame KITTI" in capsys.readouterr().out

    hpl = tmp_path / "hpl" / "train" / "0000"
    hpl.mkdir(parents=True)
    np.save(hpl / "pc1.npy", np.ones((4, 3), np.float32))
    np.save(hpl / "pc2.npy", np.ones((3, 3), np.float32))
    assert any("must correspond point by point" in p for p in check_hplflownet(tmp_path / "hpl"))
