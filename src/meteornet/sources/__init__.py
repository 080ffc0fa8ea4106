"""Sequence sources: the frames of a recording, in order, with their timestamps.

* :class:`FolderSource`: a folder of one file per frame (raw ``.bin`` of a known layout,
  ``.pcd``, ``.ply``, ``.npy``, ``.npz``, ``.txt``), in name order; timestamps from a KITTI
  ``times.txt`` (in the folder or its parent, one line per frame) when there is one.
* :class:`BagSource`: ``sensor_msgs/PointCloud2`` messages of one topic of a ROS 1 bag
  (``.bag``), a ROS 2 bag (its folder, SQLite3 or MCAP storage; bags that store no message
  definitions read with rosbags' typestore of their distribution) or a bare MCAP file
  (``.mcap``, ROS 2 CDR messages).
* :class:`OusterSource` (``[ouster]`` extra): an Ouster OSF file, or a pcap of sensor packets
  with its metadata json, through ``ouster-sdk``.
* :class:`Argoverse2Source`: the LiDAR sweeps of an Argoverse 2 sensor log (``.feather``).

Every frame is a :class:`Frame` (points, intensity, timestamp). One policy for invalid points in
every reader: points with a NaN or infinite coordinate, and returns at exactly the origin (many
drivers publish "no return" there: 18 % of an Ouster OS-1-128 scan), are dropped and counted, and
the count is said once per recording (:meth:`Source.note`, a warning at the end of the first
pass); ``keep_invalid=True`` keeps them. :func:`open_source` picks the reader from the path.
"""

from __future__ import annotations

import os
from pathlib import Path

from .argoverse import Argoverse2Source
from .bags import POINTCLOUD2, BagSource, decode_pointcloud2
from .base import CLI_NAMES, POINT_SUFFIXES, PYTHON_NAMES, BadFrame, Frame, InvalidPointsWarning, Source, invalid_mask
from .folder import FolderSource
from .ouster import OusterSource


def open_source(path: str | os.PathLike, topic: str | None = None, *, layout: str | None = None,
                metadata: str | os.PathLike | None = None, keep_invalid: bool = False,
                normalize_intensity: bool = False, names: dict[str, str] | None = None,
                pattern: str | None = None, bad_frames: str = "keep") -> Source:
    """The reader of ``path``: :class:`BagSource` for ``.bag`` / ``.mcap`` files and ROS 2 bag
    folders (with a ``metadata.yaml``), :class:`OusterSource` for ``.osf`` and ``.pcap`` files
    (``metadata``: the pcap's sensor json, default beside it), :class:`Argoverse2Source` for an
    Argoverse 2 log folder (``sensors/lidar/*.feather``), else :class:`FolderSource`
    (``layout``: the columns of its ``.bin`` frames; ``pattern``: a glob picking its frames).
    ``bad_frames``: a frame that holds no valid point comes marked (:attr:`Frame.problem`, no
    points) and one that cannot be read stops the pass (``keep``, the default), both stop it
    (``raise``), or both come marked (``skip``). ``names``: how the messages name the options (:data:`meteornet.sources.base.CLI_NAMES` on the
    command line; default: the Python arguments)."""
    p = Path(path)
    kw = {"keep_invalid": keep_invalid, "normalize_intensity": normalize_intensity, "names": names,
          "bad_frames": bad_frames}
    say = {**PYTHON_NAMES, **(names or {})}
    bag = (p.is_file() and p.suffix.lower() in (".bag", ".mcap")) or (p.is_dir() and (p / "metadata.yaml").is_file())
    if topic is not None and not bag:
        raise ValueError(f"{say['topic']} applies to bags and MCAP files; {p} is not one")
    if pattern is not None and (bag or not p.is_dir()):
        raise ValueError(f"{say['pattern']} applies to folders of point files; {p} is not one")
    if bag:
        return BagSource(p, topic, **kw)
    if layout is not None and not p.is_dir():
        raise ValueError(f"{say['layout']} applies to folders of .bin frames; {p} is not one")
    if metadata is not None and p.suffix.lower() != ".pcap":
        raise ValueError(f"{say['metadata']} applies to Ouster .pcap files; {p} is not one")
    if p.is_file() and p.suffix.lower() in (".osf", ".pcap"):
        return OusterSource(p, metadata=metadata, **kw)
    if p.is_dir() and Argoverse2Source.is_log(p):
        if pattern is not None:
            raise ValueError(f"{say['pattern']} applies to folders of point files; {p} is an Argoverse 2 log")
        return Argoverse2Source(p, **kw)
    return FolderSource(p, layout=layout, pattern=pattern, **kw)


__all__ = ["CLI_NAMES", "POINTCLOUD2", "POINT_SUFFIXES", "PYTHON_NAMES", "Argoverse2Source", "BadFrame", "BagSource",
           "FolderSource", "Frame", "InvalidPointsWarning", "OusterSource", "Source", "decode_pointcloud2", "invalid_mask", "open_source"]
