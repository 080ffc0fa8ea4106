"""Spinning multi-beam LiDAR sensors: the beam elevations, columns per revolution and spin
rate of real units, and the ray each (ring, column) fires.

Conventions (those of KITTI's Velodyne frame): x forward, y left, z up, metres. Ring 0 is
the highest beam, rings go down in elevation order. A revolution starts at azimuth 0
(straight ahead, +x) and the head spins clockwise seen from above, as Velodyne and Ouster
heads do: column ``c`` fires at azimuth ``-360 c / columns`` degrees, at time
``c / (columns * rate_hz)`` after the revolution starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sensor:
    """A spinning LiDAR. ``elevations_deg``: one per ring, ring 0 highest; ``columns``:
    firings per ring and revolution; ``range_noise``: sigma of the Gaussian range error (m);
    ``detect_range``: where a surface of albedo 1 seen head-on is detected half the time
    (returns fade as albedo x cos(incidence) / range^2; see :mod:`.raycast`)."""

    name: str
    elevations_deg: tuple[float, ...]
    columns: int
    rate_hz: float = 10.0
    min_range: float = 0.9
    max_range: float = 120.0
    range_noise: float = 0.02
    detect_range: float = 90.0
    height: float = 1.73  # mounting height above the road (KITTI's Velodyne)

    def __post_init__(self):
        el = np.asarray(self.elevations_deg, dtype=np.float64)
        if el.ndim != 1 or len(el) == 0 or not np.isfinite(el).all():
            raise ValueError(f"sensor {self.name!r}: elevations_deg must be a non-empty list of finite angles")
        if np.any(np.diff(el) >= 0):
            raise ValueError(f"sensor {self.name!r}: elevations_deg must fall strictly from ring 0 (highest) down")
        if self.columns < 1 or self.rate_hz <= 0 or not 0 <= self.min_range < self.max_range:
            raise ValueError(f"sensor {self.name!r}: needs columns >= 1, rate_hz > 0 and 0 <= min_range < max_range")

    @property
    def rings(self) -> int:
        return len(self.elevations_deg)

    def azimuths(self) -> np.ndarray:
        """(columns,) radians of each column: 0, -2 pi / C, ... (clockwise)."""
        return -2.0 * np.pi * np.arange(self.columns) / self.columns

    def column_times(self) -> np.ndarray:
        """(columns,) seconds after the revolution's start at which each column fires."""
        return np.arange(self.columns) / (self.columns * self.rate_hz)

    def directions(self) -> np.ndarray:
        """(rings, columns, 3) unit ray directions in the sensor frame."""
        el = np.deg2rad(np.asarray(self.elevations_deg, dtype=np.float64))[:, None]
        az = self.azimuths()[None, :]
        return np.stack(np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), axis=-1)


def _av2_elevations() -> tuple[float, ...]:
    upper = (7.0, -1.67, 1.67, -0.67, 14.99, -0.33, 3.33, 0.67, 1.33, 0.0, 1.0, 2.33, 0.33, -1.0, 4.67, 10.33, -6.15,
             -15.64, -3.0, -2.0, -4.0, -8.84, -4.67, -3.33, -2.67, -5.33, -1.33, -7.25, -3.67, -11.31, -2.33, -24.97)
    lower = (-6.97, 1.69, -1.64, 0.7, -14.96, 0.36, -3.3, -0.64, -1.3, 0.03, -0.97, -2.3, -0.3, 1.03, -4.63, -10.3, 6.17,
             15.66, 3.03, 2.03, 4.03, 8.87, 4.69, 3.36, 2.7, 5.36, 1.36, 7.28, 3.69, 11.33, 2.36, 25.0)
    return tuple(sorted(upper + lower, reverse=True))


def _hdl64_elevations() -> tuple[float, ...]:
    # the HDL-64E S2's two blocks of 32 lasers (nominal; each unit is calibrated): the upper from
    # +2.0 to -8.33 degrees in steps of 1/3, the lower from -8.83 to -24.33 in steps of 1/2
    upper = 2.0 - np.arange(32) / 3.0
    lower = -8.83 - 0.5 * np.arange(32)
    return tuple(float(round(v, 4)) for v in np.concatenate([upper, lower]))


#: the sensors of :func:`sensor`
SENSORS = {
    # Velodyne HDL-64E (KITTI's): 64 rings, ~1.3 M points/s at 10 Hz -> 2,083 columns (0.1728 deg)
    # detect_range from the data sheet: pavement (albedo ~0.12) to 50 m, cars and foliage (~0.8) to 120 m
    "hdl64": Sensor("hdl64", _hdl64_elevations(), columns=2083, max_range=120.0, detect_range=140.0),
    # Velodyne VLP-16: 16 rings from +15 to -15 degrees in steps of 2, 0.2 deg at 10 Hz
    "vlp16": Sensor("vlp16", tuple(float(v) for v in range(15, -16, -2)), columns=1800, max_range=100.0,
                    range_noise=0.03, detect_range=110.0),
    # Ouster-like 128 rings spaced uniformly over the OS-1-128's field of view (+20.95 to -21.82
    # degrees in the recording's metadata), 1,024 columns at 10 Hz (its 1024x10 mode); detect_range from
    # the data sheet: 10 % reflectivity to 45 m and 80 % to 120 m at 90 % detection
    "os128": Sensor("os128", tuple(float(round(v, 4)) for v in np.linspace(20.95, -21.82, 128)), columns=1024,
                    max_range=120.0, range_noise=0.015, detect_range=170.0),
    # Argoverse 2's two Velodyne VLP-32C, the lower one mounted upside down, as one 64-ring head: the
    # elevations are the median elevation of each laser_number in a real AV2 sweep (log 7fab2350, seen
    # from each unit's calibrated position), 1,800 columns (0.2 deg at 10 Hz), 200 m
    "av2": Sensor("av2", _av2_elevations(), columns=1800, max_range=200.0, range_noise=0.03, detect_range=140.0),
}


def sensor(name: str) -> Sensor:
    """A sensor of :data:`SENSORS` by name (``hdl64``, ``vlp16``, ``os128``, ``av2``)."""
    try:
        return SENSORS[name]
    except KeyError:
        raise ValueError(f"unknown LiDAR sensor {name!r}; known: {', '.join(SENSORS)}") from None
