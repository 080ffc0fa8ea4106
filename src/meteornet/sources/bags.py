"""ROS 1 / ROS 2 bags and MCAP files of ``sensor_msgs/PointCloud2`` (:class:`BagSource`),
read with the pure-Python ``rosbags`` and ``mcap`` libraries (the ``[sensors]`` extra). Fields
``x``, ``y``, ``z`` and, when present, ``intensity``, of any numeric type, at any offset and
point step (padding), little or big endian. Timestamps: the message header's stamp."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .base import BadFrame, Source, invalid_mask

POINTCLOUD2 = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2")
#: sensor_msgs/PointField datatypes
_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
#: message types of raw LiDAR packets (a driver turns them into PointCloud2)
PACKET_TYPES = ("velodyne_msgs/msg/VelodyneScan", "velodyne_msgs/VelodyneScan", "pandar_msgs/msg/PandarScan",
                "pandar_msgs/PandarScan", "nebula_msgs/msg/NebulaPackets", "ouster_sensor_msgs/msg/PacketMsg",
                "ouster_msgs/msg/PacketMsg", "hesai_msgs/msg/PandarScan")


def _is_packets(msgtype: str) -> bool:
    return msgtype in PACKET_TYPES or msgtype.endswith(("Scan", "Packets", "PacketMsg")) and "sensor_msgs" not in msgtype


def decode_pointcloud2(msg, where: str = "message", keep_invalid: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """``(points (N, 3) float32, intensity (N,) or None)`` of a ``sensor_msgs/PointCloud2``
    (any object with its fields); errors name ``where``. Invalid points (NaN or inf, or at the
    origin: :func:`meteornet.sources.invalid_mask`) are dropped unless ``keep_invalid``."""
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in ("x", "y", "z") if k not in fields]
    if missing:
        raise ValueError(f"{where}: the PointCloud2 has no field {', '.join(missing)} (fields: {', '.join(fields) or 'none'})")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    data = np.frombuffer(msg.data, dtype=np.uint8)  # bytes or the decoder's uint8 array: no copy
    if n == 0:
        return np.zeros((0, 3), dtype=np.float32), (np.zeros(0, np.float32) if "intensity" in fields else None)
    if step <= 0:
        raise ValueError(f"{where}: point_step is {step}")
    if data.size < n * step:
        raise ValueError(f"{where}: the PointCloud2 declares {n} points of {step} bytes ({n * step} bytes), "
                         f"its data holds {data.size}")
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for k in ("x", "y", "z", "intensity"):
        if k not in fields:
            continue
        f = fields[k]
        if int(f.datatype) not in _DTYPES:
            raise ValueError(f"{where}: field {k} has datatype {f.datatype}, not a sensor_msgs/PointField type (1-8)")
        size = np.dtype(_DTYPES[int(f.datatype)]).itemsize
        if int(f.offset) + size > step:
            raise ValueError(f"{where}: field {k} at offset {f.offset} ({size} bytes) lies outside the point_step {step}")
        names.append(k)
        formats.append(order + _DTYPES[int(f.datatype)])
        offsets.append(int(f.offset))
    row = int(msg.row_step) if int(msg.row_step) else step * int(msg.width)
    if int(msg.height) > 1 and row != step * int(msg.width):  # rows padded: take each row's points
        rows = [data[r * row: r * row + step * int(msg.width)] for r in range(int(msg.height))]
        data = np.concatenate(rows)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    rec = data[: n * step].view(dt)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32)
    inten = rec["intensity"].astype(np.float32) if "intensity" in names else None
    keep = ~invalid_mask(pts) if not keep_invalid else np.ones(len(pts), bool)
    if not keep.all():
        pts = pts[keep]
        inten = None if inten is None else inten[keep]
    return np.ascontiguousarray(pts), inten


def _stamp(msg, fallback_ns: int) -> float:
    h = getattr(msg, "header", None)
    st = getattr(h, "stamp", None)
    if st is not None:
        sec = getattr(st, "sec", None)
        if sec is None:  # ROS 1 Time
            sec, nsec = getattr(st, "secs", 0), getattr(st, "nsecs", 0)
        else:
            nsec = getattr(st, "nanosec", 0)
        if sec or nsec:
            return float(sec) + 1e-9 * float(nsec)
    return fallback_ns * 1e-9


class BagSource(Source):
    """The ``sensor_msgs/PointCloud2`` messages of ``topic`` (default: the only such topic)
    in a ROS 1 bag, a ROS 2 bag folder or an MCAP file, in log-time order. A ROS 2 bag that
    stores no message definitions (the Humble era and before) is read with rosbags' typestore
    of its ``ros_distro`` (metadata.yaml), else Humble's; a topic of raw sensor packets is
    refused, saying that the driver converts them to PointCloud2."""

    def __init__(self, path: str | os.PathLike, topic: str | None = None, **kw):
        super().__init__(**kw)
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path} does not exist")
        self.kind = "mcap" if self.path.is_file() and self.path.suffix.lower() == ".mcap" else "rosbags"
        topics = self._topics()
        clouds = sorted(t for t, ty in topics.items() if ty in POINTCLOUD2)
        packets = sorted(t for t, ty in topics.items() if _is_packets(ty))
        if topic is None and not clouds and packets:
            topic = packets[0]
        if topic in packets:
            raise ValueError(f"{self.path}: topic {topic} carries {topics[topic]}: raw sensor packets, not points; "
                             "convert them to sensor_msgs/PointCloud2 with the sensor's ROS driver (e.g. "
                             "velodyne_pointcloud, nebula, ouster-ros) and record that topic")
        if topic is None:
            if len(clouds) != 1:
                raise ValueError(f"{self.path}: {'no' if not clouds else len(clouds)} sensor_msgs/PointCloud2 topics "
                                 f"({', '.join(clouds) or 'topics present: ' + (', '.join(sorted(topics)) or 'none')}); "
                                 "name one with " + self.names["topic"])
            topic = clouds[0]
        elif topic not in topics:
            raise ValueError(f"{self.path} has no topic {topic!r}; topics present: "
                             + (", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"))
        elif topics[topic] not in POINTCLOUD2:
            raise ValueError(f"{self.path}: topic {topic} carries {topics[topic]}, not sensor_msgs/PointCloud2")
        self.topic = topic

    def _topics(self) -> dict[str, str]:
        self._check_magic()
        try:
            if self.kind == "mcap":
                from mcap.reader import make_reader

                with open(self.path, "rb") as f:
                    summary = make_reader(f).get_summary()
                if summary is None:
                    raise ValueError(f"{self.path}: an MCAP file without a summary section (truncated?)")
                return {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
            with self._reader() as reader:
                return {c.topic: c.msgtype for c in reader.connections}
        except ValueError:
            raise
        except Exception as e:  # noqa: BLE001 - the readers' own errors (truncated, damaged), named
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ValueError(f"{self.path} cannot be read as {'an MCAP file' if self.kind == 'mcap' else 'a bag'} "
                             f"({type(e).__name__}: {first})") from None

    def _reader(self):
        from rosbags.highlevel import AnyReader

        return AnyReader([self.path], default_typestore=self._typestore())

    def _typestore(self):
        """rosbags' typestore for bags without message definitions: the bag's ROS 2
        distribution (``ros_distro`` in metadata.yaml, rosbag2 >= Jazzy), else Humble's."""
        from rosbags.typesys import Stores, get_typestore

        distro = None
        meta = self.path / "metadata.yaml" if self.path.is_dir() else None
        if meta is not None and meta.is_file():
            import yaml

            try:
                info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
                distro = str(info.get("ros_distro") or "").upper() or None
            except yaml.YAMLError:
                distro = None
        store = getattr(Stores, f"ROS2_{distro}", None) if distro else None
        return get_typestore(store or Stores.ROS2_HUMBLE)

    def _check_magic(self) -> None:
        """A file whose first bytes are not its suffix's format is refused by name."""
        if not self.path.is_file():
            return
        with open(self.path, "rb") as f:
            head = f.read(13)
        want = {".mcap": (b"\x89MCAP0\r\n", "an MCAP file"), ".bag": (b"#ROSBAG V2.0\n", "a ROS 1 bag (#ROSBAG V2.0)")}
        magic, what = want.get(self.path.suffix.lower(), (b"", ""))
        if magic and not head.startswith(magic):
            seen = "it is empty" if not head else f"it starts with {head[:8]!r}"
            raise ValueError(f"{self.path} is not {what}: {seen}")

    def _raw(self) -> Iterator[tuple[object, int]]:
        if self.kind == "mcap":
            from mcap.reader import make_reader
            from rosbags.typesys import Stores, get_typestore

            store = get_typestore(Stores.LATEST)
            with open(self.path, "rb") as f:
                for i, (_, channel, message) in enumerate(make_reader(f).iter_messages(topics=[self.topic])):
                    if channel.message_encoding != "cdr":
                        raise ValueError(f"{self.path}: message {i} of {self.topic} is {channel.message_encoding}-encoded; "
                                         "ROS 2 CDR messages are read")
                    try:
                        msg = store.deserialize_cdr(message.data, "sensor_msgs/msg/PointCloud2")
                    except Exception as e:  # noqa: BLE001 - any decoding failure, named
                        raise ValueError(f"{self.path}: message {i} of {self.topic} is not a valid PointCloud2 ({e})") from None
                    yield msg, message.log_time
            return
        with self._reader() as reader:
            conns = [c for c in reader.connections if c.topic == self.topic]
            for i, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as e:  # noqa: BLE001
                    raise ValueError(f"{self.path}: message {i} of {self.topic} is not a valid PointCloud2 ({e})") from None
                yield msg, t

    def _frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None, float | None]]:
        for i, (msg, t) in enumerate(self._raw()):
            try:
                pts, inten = decode_pointcloud2(msg, f"{self.path}: message {i} of {self.topic}", keep_invalid=True)
            except ValueError as e:  # one message that does not decode: the reader's policy (bad_frames)
                yield BadFrame(str(e), _stamp(msg, t))
                continue
            yield pts, inten, _stamp(msg, t)
