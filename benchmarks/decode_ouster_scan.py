"""Decode the scans of an Ouster pcap or OSF file into a compact ``.npz`` the realism comparison
(``benchmarks/lidar_realism.py``) reads without ouster-sdk: per scan, the points with a return
(``xyz`` float16, sensor frame, metres: 3 cm steps at 32-64 m, enough for statistics), their ``ring`` (row of the 128 x 1024 image, 0 the top
beam, uint8) and ``reflectivity`` (uint8).

Runs where ouster-sdk is installed (it pins packages the project's environment excludes; a
virtual environment of its own: ``pip install ouster-sdk numpy``)::

    python benchmarks/decode_ouster_scan.py SCAN.pcap --metadata SCAN.json --out scan.npz
"""

from __future__ import annotations

import argparse
import os

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("path")
    ap.add_argument("--metadata")
    ap.add_argument("--out", required=True)
    ap.add_argument("--scans", type=int, default=1, help="how many scans to keep (default 1)")
    ap.add_argument("--every", type=int, default=1, help="keep every this many-th return of a scan (default 1: all)")
    ap.add_argument("--float32", action="store_true", help="xyz as float32 (default float16: statistics only)")
    a = ap.parse_args(argv)
    from ouster.sdk import core, open_source

    kw = {} if a.metadata is None else {"meta": [a.metadata]}
    src = open_source(a.path, **kw)
    info = src.sensor_info[0] if isinstance(src.sensor_info, (list, tuple)) else src.sensor_info
    lut = core.XYZLut(info)
    out = {}
    k = 0
    for item in src:
        scans = list(item.valid_frames()) if hasattr(item, "valid_frames") else [item]
        if not scans:
            continue
        scan = scans[0]
        rng = scan.field(core.ChanField.RANGE)
        xyz = lut(rng)  # (rows, columns, 3), destaggered per pixel
        valid = rng > 0
        rows = np.broadcast_to(np.arange(rng.shape[0])[:, None], rng.shape)
        keep = slice(None, None, a.every)
        out[f"xyz_{k}"] = xyz[valid][keep].astype(np.float32 if a.float32 else np.float16)
        out[f"ring_{k}"] = rows[valid][keep].astype(np.uint8)
        out[f"reflectivity_{k}"] = scan.field(core.ChanField.REFLECTIVITY)[valid][keep].astype(np.uint8)
        print(f"scan {k}: {rng.shape[0]} x {rng.shape[1]} pixels, {int(valid.sum())} with a return")
        k += 1
        if k == a.scans:
            break
    src.close()
    out["rows"] = np.int64(info.format.pixels_per_column)
    out["columns"] = np.int64(info.format.columns_per_frame)
    out["beam_altitude_angles"] = np.asarray(info.beam_altitude_angles, dtype=np.float64)
    tmp = a.out + ".part.npz"
    np.savez_compressed(tmp, **out)
    os.replace(tmp, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
