"""``sensor_msgs/NavSatFix``: WGS84 fixes as east/north metres about the first fix, yaw the heading of travel.

The conversion is exact (geodetic -> ECEF -> local ENU at the first fix; an unknown altitude is taken as 0 and
altitude only enters the conversion). Yaw at each fix is the direction to the next one; steps shorter than
:data:`GNSS_MIN_STEP_M` and the last fix inherit the previous heading, leading fixes the first heading. Fixes with
status NO_FIX or a NaN position are skipped. The type's position covariance is not read.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert.base import PoseConverter, PoseReading
from vprfuse.datasets.bags.msgtypes import NAVSATFIX

__all__ = ["CONVERTER", "GNSS_MIN_STEP_M", "geodetic_to_local_enu", "heading_of_travel", "read", "to_xyyaw"]

#: Fix-to-fix steps shorter than this (m) inherit the previous heading.
GNSS_MIN_STEP_M = 0.05
#: WGS84 semi-major axis (m) and flattening.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563


def read(msg: Any) -> PoseReading | None:
    """``(lat, lon, alt)`` of a fix; None for NO_FIX (status -1) or a NaN position."""
    if int(msg.status.status) < 0 or not (math.isfinite(msg.latitude) and math.isfinite(msg.longitude)):
        return None
    return PoseReading((float(msg.latitude), float(msg.longitude), float(msg.altitude)))


def geodetic_to_local_enu(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
    """East/north metres of WGS84 fixes about the first one (exact ECEF -> ENU; unknown altitudes taken as 0).

    Returns
    -------
    ndarray, shape (N, 2)
    """
    if len(lat_deg) == 0:
        return np.zeros((0, 2))
    e2 = WGS84_F * (2.0 - WGS84_F)
    h = np.where(np.isfinite(alt_m), alt_m, 0.0)
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
    ecef = np.column_stack(
        [
            (n + h) * np.cos(lat) * np.cos(lon),
            (n + h) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - e2) + h) * np.sin(lat),
        ]
    )
    d = ecef - ecef[0]
    lat0, lon0 = lat[0], lon[0]
    east = -np.sin(lon0) * d[:, 0] + np.cos(lon0) * d[:, 1]
    north = -np.sin(lat0) * np.cos(lon0) * d[:, 0] - np.sin(lat0) * np.sin(lon0) * d[:, 1] + np.cos(lat0) * d[:, 2]
    return np.column_stack([east, north])


def heading_of_travel(xy: np.ndarray) -> np.ndarray:
    """Yaw (rad) at each fix: direction to the next fix; short steps and the last fix inherit the previous yaw."""
    n = len(xy)
    yaw = np.full(n, np.nan)
    if n >= 2:
        step = np.diff(xy, axis=0)
        ok = np.hypot(step[:, 0], step[:, 1]) >= GNSS_MIN_STEP_M
        yaw[:-1][ok] = np.arctan2(step[ok, 1], step[ok, 0])
    valid = np.flatnonzero(np.isfinite(yaw))
    if len(valid) == 0:
        return np.zeros(n)
    # forward-fill, then back-fill the leading rows from the first valid heading
    idx = np.maximum.accumulate(np.where(np.isfinite(yaw), np.arange(n), -1))
    idx[idx < 0] = valid[0]
    return yaw[idx]


def to_xyyaw(values: np.ndarray) -> np.ndarray:
    """Stacked ``(lat, lon, alt)`` fixes, shape (N, 3), as planar poses (east m, north m, heading rad)."""
    a = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    xy = geodetic_to_local_enu(a[:, 0], a[:, 1], a[:, 2])
    return np.column_stack([xy, heading_of_travel(xy)])


CONVERTER = PoseConverter(NAVSATFIX, read, to_xyyaw, has_covariance=False)
