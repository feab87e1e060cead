"""``sensor_msgs/NavSatFix``: WGS84 fixes as east/north metres about a datum, yaw the heading of travel.

The datum is the origin of the local frame: by default the log's first fix, or one given (the reference's first fix,
so that a reference and a query share one frame; ``--datum``). The conversion is exact (geodetic -> ECEF -> local
ENU at the datum; an unknown altitude is taken as 0 and altitude only enters the conversion). Yaw at each fix is
the direction to the next one; steps shorter than :data:`GNSS_MIN_STEP_M` and the last fix inherit the previous
heading, leading fixes the first heading. Fixes with status NO_FIX or a NaN position are skipped.
The type's position covariance is not read.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert.base import PoseConverter, PoseReading
from vprfuse.datasets.bags.msgtypes import NAVSATFIX

__all__ = [
    "CONVERTER",
    "DATUM_MATCH_DEG",
    "GNSS_MIN_STEP_M",
    "datum_of",
    "first_fix",
    "geodetic_to_local_enu",
    "heading_of_travel",
    "local_enu_to_geodetic",
    "read",
    "to_xyyaw",
]

#: Fix-to-fix steps shorter than this (m) inherit the previous heading.
GNSS_MIN_STEP_M = 0.05
#: WGS84 semi-major axis (m) and flattening.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
#: Two datums closer than this in latitude and longitude (degrees, about 1 mm) are the same frame.
DATUM_MATCH_DEG = 1e-8


def read(msg: Any) -> PoseReading | None:
    """``(lat, lon, alt)`` of a fix; None for NO_FIX (status -1) or a NaN position."""
    if int(msg.status.status) < 0 or not (math.isfinite(msg.latitude) and math.isfinite(msg.longitude)):
        return None
    return PoseReading((float(msg.latitude), float(msg.longitude), float(msg.altitude)))


def _ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
    e2 = WGS84_F * (2.0 - WGS84_F)
    h = np.where(np.isfinite(alt_m), alt_m, 0.0)
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
    return np.column_stack(
        [
            (n + h) * np.cos(lat) * np.cos(lon),
            (n + h) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - e2) + h) * np.sin(lat),
        ]
    )


def _enu_rotation(lat0_deg: float, lon0_deg: float) -> np.ndarray:
    """Rows: the east, north and up unit vectors at the datum, in ECEF."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    return np.array(
        [
            [-math.sin(lon0), math.cos(lon0), 0.0],
            [-math.sin(lat0) * math.cos(lon0), -math.sin(lat0) * math.sin(lon0), math.cos(lat0)],
            [math.cos(lat0) * math.cos(lon0), math.cos(lat0) * math.sin(lon0), math.sin(lat0)],
        ]
    )


def first_fix(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> tuple[float, float, float]:
    """The default datum: the first fix as ``(lat deg, lon deg, alt m)`` (an unknown altitude as 0)."""
    alt = float(alt_m[0]) if math.isfinite(float(alt_m[0])) else 0.0
    return float(lat_deg[0]), float(lon_deg[0]), alt


def geodetic_to_local_enu(
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    alt_m: np.ndarray,
    datum: tuple[float, float, float] | None = None,
) -> np.ndarray:
    """East/north metres of WGS84 fixes about ``datum`` (exact ECEF -> ENU; unknown altitudes taken as 0).

    Parameters
    ----------
    lat_deg, lon_deg, alt_m : ndarray, shape (N,)
    datum : (lat deg, lon deg, alt m), optional
        The frame's origin; default the first fix (:func:`first_fix`).

    Returns
    -------
    ndarray, shape (N, 2)
    """
    if len(lat_deg) == 0:
        return np.zeros((0, 2))
    lat0, lon0, alt0 = first_fix(lat_deg, lon_deg, alt_m) if datum is None else datum
    d = _ecef(lat_deg, lon_deg, alt_m) - _ecef(np.array([lat0]), np.array([lon0]), np.array([alt0]))
    return (d @ _enu_rotation(lat0, lon0).T)[:, :2]


def local_enu_to_geodetic(
    east_m: np.ndarray, north_m: np.ndarray, datum: tuple[float, float, float], up_m: np.ndarray | None = None
) -> np.ndarray:
    """WGS84 ``(lat deg, lon deg, alt m)`` of local east/north(/up) metres about ``datum``: the inverse of
    :func:`geodetic_to_local_enu` (Bowring's iteration, sub-millimetre), shape (N, 3)."""
    e = np.asarray(east_m, dtype=np.float64)
    n = np.asarray(north_m, dtype=np.float64)
    u = np.zeros_like(e) if up_m is None else np.asarray(up_m, dtype=np.float64)
    lat0, lon0, alt0 = datum
    ecef = _ecef(np.array([lat0]), np.array([lon0]), np.array([alt0])) + np.column_stack([e, n, u]) @ _enu_rotation(
        lat0, lon0
    )
    x, y, z = ecef.T
    e2 = WGS84_F * (2.0 - WGS84_F)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - e2))
    for _ in range(6):
        nn = WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - nn
        lat = np.arctan2(z, p * (1.0 - e2 * nn / (nn + h)))
    nn = WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - nn
    return np.column_stack([np.degrees(lat), np.degrees(np.arctan2(y, x)), h])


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


def to_xyyaw(values: np.ndarray, datum: tuple[float, float, float] | None = None) -> np.ndarray:
    """Stacked ``(lat, lon, alt)`` fixes, shape (N, 3), as planar poses (east m, north m, heading rad) about ``datum``
    (default the first fix)."""
    a = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    xy = geodetic_to_local_enu(a[:, 0], a[:, 1], a[:, 2], datum)
    return np.column_stack([xy, heading_of_travel(xy)])


def datum_of(values: np.ndarray) -> tuple[float, float, float] | None:
    """The default datum of stacked ``(lat, lon, alt)`` fixes (None for no fix)."""
    a = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    return first_fix(a[:, 0], a[:, 1], a[:, 2]) if len(a) else None


CONVERTER = PoseConverter(NAVSATFIX, read, to_xyyaw, has_covariance=False, datum_of=datum_of)
