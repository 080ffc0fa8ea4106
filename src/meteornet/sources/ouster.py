"""Ouster recordings: OSF files and pcaps of sensor packets with their metadata json
(:class:`OusterSource`), decoded by ``ouster-sdk`` (the ``[ouster]`` extra).

Each scan (one rotation) becomes a frame: every pixel's point from ``XYZLut`` of its range, in
the sensor frame (metres), row by row of the staggered image; intensity is the REFLECTIVITY
channel (calibrated reflectivity, 0..255); the timestamp is the median of the scan's valid
column timestamps (sensor clock, seconds), the convention of a KITTI-style ``times.txt``
written from such a scan. Pixels without a return have range 0 and lie at the origin: the
invalid-point policy drops and counts them (18 % of an OS-1-128 scan).

ouster-sdk 1.0.1 pins ``rosbags==0.9.23``, which the ``[sensors]`` extra's ``rosbags>=0.10``
excludes: install ``[ouster]`` in an environment of its own.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .base import Source

INSTALL = ("reading Ouster OSF / pcap files needs ouster-sdk: pip install 'meteornet[ouster]' (in an environment of its "
           "own: ouster-sdk pins rosbags==0.9.23, which the [sensors] extra excludes)")


def _sdk():
    try:
        from ouster.sdk import core, open_source
    except ImportError:
        raise ImportError(INSTALL) from None
    return core, open_source


class OusterSource(Source):
    """The scans of an Ouster ``.osf`` file or ``.pcap`` (``metadata``: its sensor json; default:
    the one ouster-sdk finds beside it), sensor ``sensor`` of a multi-sensor recording."""

    intensity_range = (0.0, 255.0)

    def __init__(self, path: str | os.PathLike, metadata: str | os.PathLike | None = None, sensor: int = 0, **kw):
        super().__init__(**kw)
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path} does not exist")
        if self.path.suffix.lower() not in (".osf", ".pcap"):
            raise ValueError(f"{self.path}: an Ouster recording is an .osf or a .pcap file")
        self.metadata = None if metadata is None else Path(metadata)
        if self.metadata is not None and not self.metadata.is_file():
            raise FileNotFoundError(f"metadata {self.metadata} does not exist")
        self.sensor = int(sensor)
        self._open().close()  # fail here, naming the file, rather than at the first frame

    def _open(self):
        _, open_source = _sdk()
        kw = {} if self.metadata is None else {"meta": [str(self.metadata)]}
        try:
            return open_source(str(self.path), sensor_idx=self.sensor, **kw)
        except Exception as e:  # noqa: BLE001 - the SDK's errors (no metadata, damaged file), named
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            hint = "; a pcap needs its sensor metadata json: pass metadata=" if self.path.suffix.lower() == ".pcap" else ""
            raise ValueError(f"{self.path} cannot be read by ouster-sdk ({first}){hint}") from None

    def _frames(self) -> Iterator[tuple[np.ndarray, np.ndarray | None, float | None]]:
        core, _ = _sdk()
        src = self._open()
        try:
            info = src.sensor_info[0] if isinstance(src.sensor_info, (list, tuple)) else src.sensor_info
            lut = core.XYZLut(info)
            for item in src:
                frames = list(item.valid_frames()) if hasattr(item, "valid_frames") else [item]
                if not frames:
                    continue
                scan = frames[0]
                xyz = lut(scan.field(core.ChanField.RANGE)).reshape(-1, 3).astype(np.float32)
                inten = None
                if scan.has_field(core.ChanField.REFLECTIVITY):
                    inten = scan.field(core.ChanField.REFLECTIVITY).reshape(-1).astype(np.float32)
                ts = np.asarray(scan.timestamp)
                ts = ts[ts > 0]
                yield xyz, inten, (float(np.median(ts)) * 1e-9 if ts.size else None)
        finally:
            src.close()
