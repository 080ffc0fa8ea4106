"""Real sensor recordings (tests/data/real/, SOURCES.md there): each reader path on real files,
and every defect these files showed, each a test on the file that showed it."""

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from meteornet.data.formats.bin_layouts import read_bin
from meteornet.data.formats.point_files import read_points
from meteornet.sources import FolderSource, InvalidPointsWarning, open_source

REAL = Path(__file__).resolve().parent / "data" / "real"
OUSTER = REAL / "ouster_os0_10scans"
MM = REAL / "mmdet3d"
NUSC = MM / "nuscenes" / "samples" / "LIDAR_TOP" / "n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin"
LYFT = MM / "lyft" / "lidar" / "host-a017_lidar1_1236118886501000046.bin"
KITTI = MM / "kitti" / "training" / "velodyne" / "000000.bin"
SEMKITTI = MM / "semantickitti" / "sequences" / "00" / "velodyne" / "000000.bin"


# ----------------------------------------------------------------------------- 1. .bin layouts

def test_nuscenes_bin_is_read_with_its_five_columns_by_its_folder_convention():
    xyz, extra, layout = read_bin(NUSC)
    assert layout == "nuscenes" and xyz.shape == (100, 3)
    assert extra["intensity"].max() == 234 and set(np.unique(extra["ring"])) <= set(range(32))
    assert np.abs(xyz).max() < 30  # metres, not intensities read as z


def test_a_nuscenes_bin_outside_its_folder_is_refused_with_the_layout_that_fits(tmp_path):
    """The silent misread: 500 floats read as 125 KITTI points, z up to 234."""
    copy = tmp_path / "frame.bin"
    shutil.copy(NUSC, copy)
    with pytest.raises(ValueError, match=r"read as kitti .* its values are not points: .* holds integers 1\.\.255 "
                                         r".*it reads as nuscenes .*--bin-fields nuscenes"):
        read_bin(copy)
    xyz, extra, _ = read_bin(copy, "nuscenes")
    np.testing.assert_array_equal(xyz, read_bin(NUSC)[0])
    assert read_points(copy, layout="nuscenes").shape == (100, 3)


def test_lyft_bin_needs_its_layout_and_says_so():
    with pytest.raises(ValueError, match=r"25 floats is not a multiple of 4 \(truncated\?\); it fits nuscenes \(5 floats\)"):
        read_bin(LYFT)
    xyz, extra, layout = read_bin(LYFT, "lyft")
    assert layout == "nuscenes" and xyz.shape == (5, 3) and "ring" in extra


@pytest.mark.parametrize("path,n", [(KITTI, 800), (SEMKITTI, 50)])
def test_kitti_bins_read_as_kitti(path, n):
    xyz, extra, layout = read_bin(path)
    assert layout == "kitti" and xyz.shape == (n, 3) and 0 <= extra["intensity"].min() <= extra["intensity"].max() <= 1


def test_an_unknown_layout_is_named():
    with pytest.raises(ValueError, match="unknown .bin layout 'waymo': use one of kitti, nuscenes, xyz"):
        read_bin(KITTI, "waymo")


# ----------------------------------------------------------------------------- 2. ROS 2 bags without definitions

def test_a_humble_bag_of_velodyne_packets_is_refused_by_name():
    pytest.importorskip("rosbags")
    with pytest.raises(ValueError, match=r"topic /velodyne_packets carries velodyne_msgs/msg/VelodyneScan: raw sensor "
                                         r"packets, not points; convert them to sensor_msgs/PointCloud2"):
        open_source(REAL / "nebula_vlp16_bag")


def _ouster_frames():
    return list(FolderSource(OUSTER / "velodyne"))


def _cloud_msg(store, f, ros1=False):
    """A sensor_msgs/PointCloud2 of a frame (x, y, z, intensity float32), stamped with its time."""
    from .test_sources import _pointcloud2

    return _pointcloud2(store, f.points, f.intensity, f.timestamp, ros1=ros1)


def _write_ros2(path, frames, version, storage="SQLITE3"):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=max(version, 8), storage_plugin=getattr(StoragePlugin, storage)) as w:
        c = w.add_connection("/os_cloud_node/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        for f in frames:
            w.write(c, int(f.timestamp * 1e9), store.serialize_cdr(_cloud_msg(store, f), "sensor_msgs/msg/PointCloud2"))
    if version == 5:
        _as_humble_bag(path)


def _as_humble_bag(path):
    """Rewrite a version-8 SQLite3 bag as rosbag2 of the Humble era writes it (storage version 5,
    database schema 3): no message definitions, no type hashes, as the real VLP-16 bag beside."""
    import sqlite3

    import yaml

    db_path = next(path.glob("*.db3"))
    with sqlite3.connect(db_path) as db:
        db.execute("DROP TABLE message_definitions")
        db.execute("ALTER TABLE topics DROP COLUMN type_description_hash")
        db.execute("DELETE FROM schema")
        db.execute("INSERT INTO schema VALUES (3, 'humble')")
        db.execute("DELETE FROM metadata")
    meta = yaml.safe_load((path / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["version"] = 5
    for k in ("custom_data", "ros_distro"):
        info.pop(k, None)
    for t in info["topics_with_message_count"]:
        t["topic_metadata"].pop("type_description_hash", None)
        t["topic_metadata"]["offered_qos_profiles"] = ""
    (path / "metadata.yaml").write_text(yaml.safe_dump(meta))


@pytest.mark.parametrize("version,storage", [(5, "SQLITE3"), (9, "SQLITE3"), (9, "MCAP")])
def test_the_ouster_sequence_through_ros2_bags_of_every_era(tmp_path, version, storage):
    """Storage version 5 stores no message definitions (Humble and before): read with the
    default typestore; the points and timestamps equal the folder's."""
    pytest.importorskip("rosbags")
    frames = _ouster_frames()
    _write_ros2(tmp_path / "bag", frames, version, storage)
    if version == 5:
        import sqlite3

        with sqlite3.connect(tmp_path / "bag" / "bag.db3") as db:
            assert "message_definitions" not in {r[0] for r in db.execute("select name from sqlite_master")}
    got = list(open_source(tmp_path / "bag"))
    assert len(got) == 10
    for a, b in zip(got, frames):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.intensity, b.intensity)
        assert a.timestamp == pytest.approx(b.timestamp, abs=1e-6)


def test_the_ouster_sequence_through_a_ros1_bag_and_an_mcap_file(tmp_path):
    pytest.importorskip("rosbags")
    pytest.importorskip("mcap")
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    frames = _ouster_frames()
    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(tmp_path / "drive.bag") as w:
        c = w.add_connection("/os_cloud_node/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        for f in frames:
            w.write(c, int(f.timestamp * 1e9), store.serialize_ros1(_cloud_msg(store, f, ros1=True),
                                                                    "sensor_msgs/msg/PointCloud2"))
    _write_ros2(tmp_path / "ros2", frames, 9, "MCAP")
    mcap = next((tmp_path / "ros2").glob("*.mcap"))
    for path in (tmp_path / "drive.bag", mcap):
        got = list(open_source(path))
        assert len(got) == 10, path
        for a, b in zip(got, frames):
            np.testing.assert_array_equal(a.points, b.points)
            assert a.timestamp == pytest.approx(b.timestamp, abs=1e-6)


# ----------------------------------------------------------------------------- 3. invalid points, one policy

def _organised_with_holes(tmp_path):
    """An organised (H, W, 4) cloud from the Ouster scan with the holes a driver leaves: NaN
    rows (a depth camera's) and points at the origin (a LiDAR's 'no return')."""
    f = _ouster_frames()[0]
    n = 40 * 38
    arr = np.concatenate([f.points[:n], f.intensity[:n, None]], 1).reshape(40, 38, 4).copy()
    arr[0, :10, :3] = np.nan
    arr[5, :7, :3] = 0.0
    return arr


def test_invalid_points_are_dropped_counted_and_said_once(tmp_path):
    arr = _organised_with_holes(tmp_path)
    seq = tmp_path / "seq"
    seq.mkdir()
    for i in range(3):
        np.save(seq / f"{i:06d}.npy", arr)
    src = open_source(seq)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames = list(src)
    assert [f.dropped for f in frames] == [17, 17, 17] and all(len(f.points) == 40 * 38 - 17 for f in frames)
    said = [w for w in caught if issubclass(w.category, InvalidPointsWarning)]
    assert len(said) == 1 and "dropped 51 invalid points of 4,560" in str(said[0].message)
    assert str(said[0].message).endswith("a sensor's 'no return'); keep_invalid=True keeps them")  # the argument's name
    from meteornet.sources import CLI_NAMES

    cli_src = open_source(seq, names=CLI_NAMES)
    list(cli_src)
    assert cli_src.note().endswith("--keep-invalid keeps them")  # the option's name on the command line
    assert np.isfinite(frames[0].points).all() and not (frames[0].points == 0).all(1).any()
    kept = list(open_source(seq, keep_invalid=True))
    assert len(kept[0].points) == 40 * 38 and kept[0].dropped == 0


# ----------------------------------------------------------------------------- 4-6. folders: times.txt, intensity, organised

def test_times_txt_inside_the_frames_folder_is_not_a_frame(tmp_path):
    seq = tmp_path / "velodyne"
    shutil.copytree(OUSTER / "velodyne", seq)
    shutil.copy(OUSTER / "times.txt", seq / "times.txt")
    frames = list(open_source(seq))
    assert len(frames) == 10
    assert [f.timestamp for f in frames] == pytest.approx(np.loadtxt(OUSTER / "times.txt").tolist())
    txt = tmp_path / "txt"
    txt.mkdir()
    for i, f in enumerate(frames[:3]):
        np.savetxt(txt / f"{i:06d}.txt", np.concatenate([f.points, f.intensity[:, None]], 1))
    (txt / "times.txt").write_text("0.0\n0.1\n0.2\n")
    got = list(open_source(txt))
    assert len(got) == 3 and [g.timestamp for g in got] == [0.0, 0.1, 0.2]


def test_intensity_is_read_from_every_format_that_has_it(tmp_path):
    pypcd4 = pytest.importorskip("pypcd4")
    f = _ouster_frames()[0]
    assert f.intensity is not None and f.intensity.max() > 1  # the Ouster's 0..255 reflectivity
    pcd = tmp_path / "pcd"
    pcd.mkdir()
    pc = pypcd4.PointCloud.from_xyzi_points(np.concatenate([f.points, f.intensity[:, None]], 1))
    pc.save(pcd / "000000.pcd")
    npy = tmp_path / "npy"
    npy.mkdir()
    np.save(npy / "000000.npy", np.concatenate([f.points, f.intensity[:, None]], 1))
    for folder in (pcd, npy):
        (got,) = list(open_source(folder))
        np.testing.assert_allclose(got.intensity, f.intensity)
        (unit,) = list(open_source(folder, normalize_intensity=True))
        np.testing.assert_allclose(unit.intensity, f.intensity / 255.0, rtol=1e-6)
    (kitti,) = list(open_source(KITTI.parent, normalize_intensity=True))  # reflectance 0..1 stays
    np.testing.assert_allclose(kitti.intensity, read_bin(KITTI)[1]["intensity"])


def test_an_organised_cloud_is_flattened_and_a_bad_shape_quotes_the_file(tmp_path):
    arr = _organised_with_holes(tmp_path)
    seq = tmp_path / "seq"
    seq.mkdir()
    np.save(seq / "000000.npy", arr)
    (f,) = list(open_source(seq, keep_invalid=True))
    np.testing.assert_array_equal(f.points, arr.reshape(-1, 4)[:, :3])
    np.testing.assert_array_equal(f.intensity, arr.reshape(-1, 4)[:, 3])
    bad = tmp_path / "bad"
    bad.mkdir()
    np.save(bad / "000000.npy", np.zeros((64, 512, 2), np.float32))
    with pytest.raises(ValueError, match=r"000000.npy: one frame of points \(N, 3\+\) or an organised cloud "
                                         r"\(H, W, 3\+\) expected, got shape \(64, 512, 2\)"):
        list(open_source(bad))


# ----------------------------------------------------------------------------- 7. streams of real scans

@pytest.fixture(scope="module")
def seg_ckpt(tmp_path_factory):
    from .engine.helpers import tiny_run

    return tiny_run("seg", tmp_path_factory.mktemp("seg") / "run", "train.epochs=1", "data.params.num_points=300")


def test_predict_stream_labels_every_point_of_every_ouster_frame(tmp_path, seg_ckpt, capsys):
    from meteornet.cli import main
    from meteornet.data.registry import class_names

    out = tmp_path / "labels.npz"
    assert main(["predict", "--stream", "--checkpoint", str(seg_ckpt), "--input", str(OUSTER / "velodyne"),
                 "--output", str(out)]) == 0
    assert "8 windows" in capsys.readouterr().out  # 10 scans, windows of 3
    frames = _ouster_frames()
    with np.load(out) as z:
        assert list(z["frames"]) == list(range(2, 10)) and str(z["time_source"]) == str(OUSTER / "times.txt")
        assert list(z["class_names"]) == list(class_names("synthetic_seg"))
        for i in range(2, 10):  # every point of the scan, not the 300 the network saw
            np.testing.assert_array_equal(z[f"points_{i}"], frames[i].points)
            assert z[f"labels_{i}"].shape == (len(frames[i].points),)
            assert z[f"labels_{i}"].min() >= 0 and z[f"labels_{i}"].max() < len(z["class_names"])
        np.testing.assert_allclose(z["timestamps"], np.loadtxt(OUSTER / "times.txt")[2:])


def test_a_dropped_scan_is_noticed_on_real_timestamps(tmp_path, seg_ckpt):
    from meteornet.engine.run import load_run
    from meteornet.stream import Stream

    frames = [f for f in _ouster_frames() if f.index != 5]  # the scan at 6847.35 s lost
    stream = Stream(load_run(seg_ckpt).model, num_points=300)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for f in frames:
            stream.push(f.points, timestamp=f.timestamp)
    gaps = [str(w.message) for w in caught if "after the previous one" in str(w.message)]
    assert len(gaps) == 1 and "0.200 s after the previous one" in gaps[0]


# ----------------------------------------------------------------------------- Argoverse 2: a real scene-flow pair

AV2 = REAL / "av2_7fab2350"


def test_argoverse2_log_through_open_source():
    pytest.importorskip("pyarrow")
    frames = list(open_source(AV2))
    assert len(frames) == 2 and [len(f.points) for f in frames] == [24808, 24867]
    assert frames[0].timestamp == pytest.approx(315966265.259836) and frames[1].timestamp - frames[0].timestamp == \
        pytest.approx(0.100196, abs=1e-6)
    assert 0 <= frames[0].intensity.min() and frames[0].intensity.max() <= 255


def test_argoverse2_flow_pair_and_its_conventions():
    """A static point's flow is ego1_SE3_ego0 @ p - p (the ego motion of ego_motion.npz, equal to
    the city poses' to float32 rounding); the baselines rank as they must."""
    pytest.importorskip("pyarrow")
    from meteornet.data.real.argoverse2_flow import av2_flow_metrics, city_poses, read_av2_flow_pair

    pair = read_av2_flow_pair(AV2)
    assert pair.points1.shape == pair.flow.shape == (24808, 3) and pair.points2.shape == (24867, 3)
    static_bg = (pair.classes == 0) & ~pair.dynamic
    np.testing.assert_allclose(pair.flow[static_bg], pair.ego_flow()[static_bg], atol=1e-4)
    poses = city_poses(AV2)
    t0, t1 = pair.timestamps
    np.testing.assert_allclose(np.linalg.inv(poses[t1]) @ poses[t0], pair.ego_motion, atol=2e-3)
    assert av2_flow_metrics(pair.flow, pair)["epe3d"] == 0.0
    zero, ego = av2_flow_metrics(np.zeros_like(pair.flow), pair), av2_flow_metrics(pair.ego_flow(), pair)
    assert ego["epe_background_static"] < 1e-4 < zero["epe_background_static"]
    assert ego["epe_three_way"] < zero["epe_three_way"] and ego["epe_foreground_dynamic"] > 0.3  # movers: ego can't know
    m = pair.eval_mask()
    assert zero["num_points"] == int(m.sum()) and not pair.is_ground[m].any() and np.abs(pair.points1[m, :2]).max() <= 50
    assert zero["num_foreground_dynamic"] + zero["num_foreground_static"] + zero["num_background_static"] == \
        zero["num_points"] - int((m & (pair.classes == 0) & pair.dynamic).sum())


def _hpl_folder(root, pair, axes):
    """The AV2 pair as an HPLFlowNet-style sample (pc2 = pc1 + flow), in ``axes``."""
    p1, p2 = pair.points1, pair.points1 + pair.flow
    if axes == "camera":  # x right = -y_ego, y down = -z_ego, z forward = x_ego
        cam = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], np.float32)
        p1, p2 = p1 @ cam.T, p2 @ cam.T
    d = root / "000000"
    d.mkdir(parents=True)
    np.save(d / "pc1.npy", p1.astype(np.float32))
    np.save(d / "pc2.npy", p2.astype(np.float32))
    return root


def test_hplflownet_depth_cut_knows_the_axes(tmp_path):
    """The original cut keeps z < 35 in camera axes: on a 360-degree LiDAR pair, every point
    behind the car survives it, and in ego axes (z up) every point does. data check names
    both; axes=ego cuts on the horizontal range."""
    pytest.importorskip("pyarrow")
    from meteornet.data.real.argoverse2_flow import read_av2_flow_pair
    from meteornet.data.real.flow_checks import check_hplflownet
    from meteornet.data.real.hplflownet import HPLFlowNetFolders

    pair = read_av2_flow_pair(AV2)
    ego = _hpl_folder(tmp_path / "ego", pair, "ego")
    cam = _hpl_folder(tmp_path / "cam", pair, "camera")
    (problem,) = check_hplflownet(ego)
    assert "spread least along z" in problem and "set data.params.axes=ego" in problem
    (problem,) = check_hplflownet(cam)
    assert "points lie behind the camera" in problem and "data.params.axes=ego" in problem
    assert check_hplflownet(ego, axes="ego") == []
    (p1, _), *_ = HPLFlowNetFolders(ego, axes="ego").read(0)
    assert np.hypot(p1[:, 0], p1[:, 1]).max() < 35 and (p1[:, 0] < -10).any()  # every direction, not only ahead
    (c1, _), *_ = HPLFlowNetFolders(cam).read(0)
    assert (c1[:, 2] < -30).any()  # the original rule, kept as the default: the points behind survive


@pytest.mark.slow
def test_show_draws_a_recording_with_the_networks_labels(tmp_path, seg_ckpt, capsys):
    pytest.importorskip("matplotlib")
    from PIL import Image

    from meteornet.cli import main

    out = tmp_path / "ouster.png"
    assert main(["show", "--checkpoint", str(seg_ckpt), "--input", str(OUSTER / "velodyne"), "--output", str(out),
                 "--index", "5"]) == 0
    assert "window 5, the network's output at every point of the frame" in capsys.readouterr().out
    assert Image.open(out).size == (960, 480)
    assert main(["show", "--checkpoint", str(seg_ckpt), "--input", str(OUSTER / "velodyne"), "--output",
                 str(tmp_path / "x.gif"), "--index", "6", "--count", "3"]) == 1
    err = capsys.readouterr().err
    assert "--index 6 --count 3: " in err and "gives 8 windows" in err


def test_predict_leaves_invalid_points_out_and_keeps_every_row(tmp_path, seg_ckpt, capsys):
    """The same policy in `meteornet predict`: the holes of an organised cloud stay out of the
    network's input, and their rows get label -1, so the output still lines up with the file."""
    from meteornet.cli import main

    arr = _organised_with_holes(tmp_path)
    files = []
    for i in range(3):
        np.save(tmp_path / f"f{i}.npy", arr.reshape(-1, 4)[:, :3])
        files.append(str(tmp_path / f"f{i}.npy"))
    assert main(["predict", "--checkpoint", str(seg_ckpt), "--input", *files, "--output", str(tmp_path / "p.npz")]) == 0
    assert "51 invalid points (NaN, inf or at the origin" in capsys.readouterr().err
    with np.load(tmp_path / "p.npz") as z:
        labels = z["labels_2"]
        bad = ~np.isfinite(arr.reshape(-1, 4)[:, :3]).all(1) | (arr.reshape(-1, 4)[:, :3] == 0).all(1)
        assert labels.shape == (40 * 38,) and (labels[bad] == -1).all() and (labels[~bad] >= 0).all()
        assert int(z["invalid_points"]) == 51


def test_predict_reads_a_nuscenes_bin_with_its_layout(tmp_path, seg_ckpt, capsys):
    from meteornet.cli import main

    copies = []
    for i in range(3):
        shutil.copy(NUSC, tmp_path / f"{i}.bin")
        copies.append(str(tmp_path / f"{i}.bin"))
    assert main(["predict", "--checkpoint", str(seg_ckpt), "--input", *copies, "--output", str(tmp_path / "p.npz")]) == 1
    assert "--bin-fields nuscenes" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(seg_ckpt), "--input", *copies, "--output", str(tmp_path / "p.npz"),
                 "--bin-fields", "nuscenes"]) == 0
    with np.load(tmp_path / "p.npz") as z:
        assert z["points_0"].shape == (100, 3) and np.abs(z["points_0"]).max() < 30
