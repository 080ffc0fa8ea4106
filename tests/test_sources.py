"""Sequence sources: folders of frames, ROS 1 / ROS 2 bags and MCAP files written here with
the libraries themselves, read back point for point; bad input named."""

import numpy as np
import pytest

from meteornet.sources import BagSource, FolderSource, decode_pointcloud2, open_source

rosbags = pytest.importorskip("rosbags")
pytest.importorskip("mcap")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TOPIC = "/velodyne_points"


def _cloud(n, seed):
    g = np.random.default_rng(seed)
    return (g.random((n, 3)) * 20 - 10).astype(np.float32), g.random(n).astype(np.float32)


def _pointcloud2(store, pts, inten, stamp, *, big=False, pad=0, dtype=np.float32, ros1=False):
    """A PointCloud2 of fields x, y, z (``dtype``), intensity (float32), ``pad`` bytes after."""
    T = store.types
    code = {np.float32: 7, np.float64: 8}[dtype]
    size = np.dtype(dtype).itemsize
    order = ">" if big else "<"
    rec = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": [order + np.dtype(dtype).str[1:]] * 3 + [order + "f4"],
                    "offsets": [0, size, 2 * size, 3 * size], "itemsize": 3 * size + 4 + pad})
    arr = np.zeros(len(pts), dtype=rec)
    arr["x"], arr["y"], arr["z"], arr["intensity"] = pts[:, 0], pts[:, 1], pts[:, 2], inten
    F = T["sensor_msgs/msg/PointField"]
    fields = [F(name=k, offset=o, datatype=c, count=1) for k, o, c in
              (("x", 0, code), ("y", size, code), ("z", 2 * size, code), ("intensity", 3 * size, 7))]
    Time = T["builtin_interfaces/msg/Time"]
    hdr = dict(stamp=Time(sec=int(stamp), nanosec=int(round((stamp % 1) * 1e9))), frame_id="velodyne")
    if ros1:
        hdr["seq"] = 0
    return T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](**hdr), height=1, width=len(pts), fields=fields, is_bigendian=big,
        point_step=rec.itemsize, row_step=rec.itemsize * len(pts), data=np.frombuffer(arr.tobytes(), np.uint8),
        is_dense=True)


FRAMES = [_cloud(n, i) for i, n in enumerate((300, 0, 257))]  # a frame with zero points in the middle
STAMPS = [100.0, 100.1, 100.25]
PCL = "sensor_msgs/msg/PointCloud2"


def _check(frames, **kw):
    assert [f.index for f in frames] == [0, 1, 2]
    for f, (pts, inten), t in zip(frames, FRAMES, STAMPS):
        np.testing.assert_array_equal(f.points, pts)
        np.testing.assert_array_equal(f.intensity, inten)
        assert f.timestamp == pytest.approx(t, abs=1e-9)


def _write_ros2(path, storage, msgs=None, **kw):
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=9, storage_plugin=getattr(StoragePlugin, storage)) as w:
        c = w.add_connection(TOPIC, PCL, typestore=store)
        w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        for i, ((pts, inten), t) in enumerate(zip(FRAMES, STAMPS)):
            data = msgs[i] if msgs and i in msgs else store.serialize_cdr(_pointcloud2(store, pts, inten, t, **kw), PCL)
            w.write(c, int(t * 1e9), data)


@pytest.mark.parametrize("storage", ["SQLITE3", "MCAP"])
@pytest.mark.parametrize("layout", [{}, {"big": True}, {"pad": 4}, {"dtype": np.float64, "pad": 3}],
                         ids=["le", "big-endian", "padded", "float64-padded"])
def test_ros2_bags(tmp_path, storage, layout):
    _write_ros2(tmp_path / "bag", storage, **layout)
    src = open_source(tmp_path / "bag")
    assert isinstance(src, BagSource) and src.topic == TOPIC
    _check(list(src))


def test_ros1_bag(tmp_path):
    from rosbags.rosbag1 import Writer

    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(tmp_path / "run.bag") as w:
        c = w.add_connection(TOPIC, PCL, typestore=store)
        for (pts, inten), t in zip(FRAMES, STAMPS):
            w.write(c, int(t * 1e9), store.serialize_ros1(_pointcloud2(store, pts, inten, t, ros1=True), PCL))
    _check(list(open_source(tmp_path / "run.bag")))


def _write_mcap(path, bad_index=None):
    from mcap.writer import Writer

    store = get_typestore(Stores.ROS2_HUMBLE)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema(name=PCL, encoding="ros2msg", data=store.generate_msgdef(PCL)[0].encode())
        ch = w.register_channel(topic=TOPIC, message_encoding="cdr", schema_id=schema)
        for i, ((pts, inten), t) in enumerate(zip(FRAMES, STAMPS)):
            data = b"\x00\x01 not a cloud" if i == bad_index else store.serialize_cdr(_pointcloud2(store, pts, inten, t), PCL)
            w.add_message(ch, log_time=int(t * 1e9), data=data, publish_time=int(t * 1e9))
        w.finish()


def test_bare_mcap_file(tmp_path):
    _write_mcap(tmp_path / "drive.mcap")
    _check(list(open_source(tmp_path / "drive.mcap")))


def test_a_malformed_message_is_named_by_its_index(tmp_path):
    _write_mcap(tmp_path / "bad.mcap", bad_index=1)
    frames = iter(open_source(tmp_path / "bad.mcap"))
    next(frames)
    with pytest.raises(ValueError, match=r"message 1 of /velodyne_points is not a valid PointCloud2"):
        next(frames)
    store = get_typestore(Stores.ROS2_HUMBLE)
    short = _pointcloud2(store, *FRAMES[0], 1.0)
    short = type(short)(**{**{k: getattr(short, k) for k in short.__dataclass_fields__}, "data": short.data[:100]})
    _write_ros2(tmp_path / "short", "SQLITE3", msgs={2: store.serialize_cdr(short, PCL)})
    with pytest.raises(ValueError, match=r"message 2 of /velodyne_points: the PointCloud2 declares 300 points of 16 bytes "
                                         r"\(4800 bytes\), its data holds 100"):
        list(open_source(tmp_path / "short"))


def test_a_missing_topic_lists_the_topics_present(tmp_path):
    _write_ros2(tmp_path / "bag", "SQLITE3")
    with pytest.raises(ValueError, match=r"has no topic '/points'; topics present: /imu \(sensor_msgs/msg/Imu\), "
                                         r"/velodyne_points \(sensor_msgs/msg/PointCloud2\)"):
        BagSource(tmp_path / "bag", "/points")
    with pytest.raises(ValueError, match="topic /imu carries sensor_msgs/msg/Imu, not sensor_msgs/PointCloud2"):
        BagSource(tmp_path / "bag", "/imu")


def test_missing_fields_and_nan_points():
    store = get_typestore(Stores.ROS2_HUMBLE)
    pts, inten = _cloud(10, 0)
    pts[3, 1] = np.nan
    msg = _pointcloud2(store, pts, inten, 1.0)
    got, gi = decode_pointcloud2(msg)
    assert got.shape == (9, 3) and gi.shape == (9,)
    np.testing.assert_array_equal(got, np.delete(pts, 3, axis=0))
    msg.fields = [f for f in msg.fields if f.name != "z"]
    with pytest.raises(ValueError, match="the PointCloud2 has no field z"):
        decode_pointcloud2(msg)


def test_folder_of_kitti_frames_with_times(tmp_path):
    seq = tmp_path / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    clouds = [_cloud(n, n) for n in (100, 120)]
    for i, (pts, inten) in enumerate(clouds):
        np.concatenate([pts, inten[:, None]], 1).astype("<f4").tofile(seq / "velodyne" / f"{i:06d}.bin")
    (seq / "times.txt").write_text("0.000000e+00\n1.036500e-01\n")
    frames = list(open_source(seq / "velodyne"))
    assert [f.timestamp for f in frames] == [0.0, pytest.approx(0.10365)]
    for f, (pts, inten) in zip(frames, clouds):
        np.testing.assert_array_equal(f.points, pts)
        np.testing.assert_array_equal(f.intensity, inten)
    npy = tmp_path / "npy"
    npy.mkdir()
    np.save(npy / "b.npy", clouds[1][0])
    np.save(npy / "a.npy", clouds[0][0])
    got = list(FolderSource(npy))
    assert got[0].timestamp is None and np.array_equal(got[0].points, clouds[0][0])
    (npy / "c.ply").write_text("")
    with pytest.raises(ValueError, match="mixes point files of kinds .npy, .ply"):
        FolderSource(npy)
    with pytest.raises(ValueError, match="topic= applies to bags and MCAP files"):
        open_source(seq / "velodyne", topic="/x")
