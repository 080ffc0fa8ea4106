"""`meteornet data generate lidar`: the files are what the real-data readers read, with the
simulator's labels and flow, and nothing is overwritten."""

import json

import numpy as np
import pytest
import torch

pytest.importorskip("trimesh")

from meteornet.cli import main  # noqa: E402
from meteornet.data.real.kitti import read_velodyne  # noqa: E402
from meteornet.data.generated.lidar_seq import CLASSES  # noqa: E402
from meteornet.data.real.scene_flow_files import KITTIMultiFrame  # noqa: E402


def test_generate_lidar_writes_kitti_style_files_the_readers_take(tmp_path, capsys):
    out = tmp_path / "drive"
    assert main(["data", "generate", "lidar", "--sensor", "vlp16", "--frames", "5", "--seed", "3", "--slices", "2",
                 "--out", str(out)]) == 0
    assert "wrote 5 vlp16 frames" in capsys.readouterr().out
    meta = json.loads((out / "meta.json").read_text())
    assert meta["classes"] == list(CLASSES) and meta["rings"] == 16 and meta["frames"] == 5
    poses = np.loadtxt(out / "poses.txt")
    assert poses.shape == (5, 12)
    step = np.diff(poses[:, 3])  # x of the sensor: the ego drives +x at its speed, 0.1 s per frame
    np.testing.assert_allclose(step, meta["ego_speed"] * 0.1, rtol=1e-6)
    for f in range(5):
        scan = read_velodyne(out / "velodyne" / f"{f:06d}.bin")
        label = np.fromfile(out / "labels" / f"{f:06d}.label", dtype=np.uint32)
        flow = np.load(out / "flow" / f"{f:06d}.npz")
        assert scan.shape[1] == 4 and len(label) == len(scan) == len(flow["flow"]) > 5000
        cls, inst = label & 0xFFFF, label >> 16
        assert cls.max() < len(CLASSES) and (inst[np.isin(cls, [CLASSES.index("road"), CLASSES.index("building")])] == 0).all()
        assert (inst[cls == CLASSES.index("car")] > 0).all()
        ring_el = np.rad2deg(np.arcsin(scan[:, 2] / np.linalg.norm(scan[:, :3], axis=1)))
        assert ring_el.min() > -15.5 and ring_el.max() < 15.5  # the VLP-16's field of view
        still = np.linalg.norm(flow["flow_static_ego"], axis=1) < 1e-6
        np.testing.assert_allclose(flow["flow"][still, 0], -meta["ego_speed"] * 0.1, atol=1e-3)
    # MeteorNet's multi-frame KITTI samples, as the kitti_meteornet dataset reads them
    ds = KITTIMultiFrame(out / "kitti_meteornet", "train", num_frames=3, num_points=512)
    assert len(ds) == 2
    item = ds[0]
    assert item["points"].shape == (3, 512, 3) and item["flow"].shape == (512, 3) and bool(item["mask"].all())
    first = np.load(out / "kitti_meteornet" / "000000.npz")
    np.testing.assert_array_equal(first["points1"].astype(np.float32), read_velodyne(out / "velodyne" / "000000.bin")[:, :3])
    assert torch.isfinite(item["flow"]).all()
    # nothing is overwritten
    before = (out / "velodyne" / "000000.bin").read_bytes()
    assert main(["data", "generate", "lidar", "--frames", "1", "--out", str(out)]) == 1
    assert "exists and is not an empty folder" in capsys.readouterr().err
    assert (out / "velodyne" / "000000.bin").read_bytes() == before
