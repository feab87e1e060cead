"""One ground-truth frame for a reference and its query.

Labels, VPR fixes and every score compare a query's ground truth with the reference's, so the two must be metres in
one frame. Pose types (``Odometry``, ``PoseStamped``, ...) carry their own frame, which vprfuse cannot check; a
geodetic ground truth (``NavSatFix``) becomes metres about a datum recorded in the traverse as
``metadata["gt_datum"]`` (``lat_deg``, ``lon_deg``, ``alt_m``, ``source``). :func:`share_ground_truth_frame`
re-expresses a query's geodetic ground truth about the reference's datum, and refuses a pair whose ground truths
cannot share a frame (one geodetic, one a pose type; or a geodetic one whose datum was not recorded).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert.navsatfix import DATUM_MATCH_DEG, geodetic_to_local_enu, local_enu_to_geodetic
from vprfuse.datasets.bags.msgtypes import NAVSATFIX
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError, DataError

__all__ = ["Datum", "datum_of", "parse_datum", "reexpress_about", "same_datum", "share_ground_truth_frame"]

#: A datum: (latitude deg, longitude deg, altitude m).
Datum = tuple[float, float, float]
#: Heading is re-measured over this step (m) when a ground truth moves to another datum.
_HEADING_STEP_M = 1.0


def parse_datum(text: str, where: str = "--datum") -> Datum:
    """``LAT,LON[,ALT]`` (degrees, degrees, metres; altitude default 0) as a datum.

    Raises
    ------
    ConfigError
        Not two or three numbers, or a latitude outside [-90, 90] / longitude outside [-180, 180].
    """
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{where}: expected LAT,LON or LAT,LON,ALT (degrees, degrees, metres), got {text!r}")
    lat, lon = values[0], values[1]
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ConfigError(f"{where}: expected latitude in [-90, 90] and longitude in [-180, 180] degrees, got {text!r}")
    return lat, lon, values[2] if len(values) == 3 else 0.0


def _gt_type(tr: Traverse) -> str | None:
    topics = tr.metadata.get("topics")
    gt = topics.get("gt") if isinstance(topics, dict) else None
    return gt.get("type") if isinstance(gt, dict) else None


def datum_of(tr: Traverse) -> Datum | None:
    """The datum a traverse's geodetic ground truth is metres about, or None (a pose type, or no ground truth).

    Raises
    ------
    DataError
        The ground truth is ``NavSatFix`` but its datum is not recorded, or the record is malformed.
    """
    if tr.gt_xyyaw is None:
        return None
    rec = tr.metadata.get("gt_datum")
    if rec is None:
        if _gt_type(tr) == NAVSATFIX:
            raise DataError(
                f"{tr.source}: field 'metadata.gt_datum' is missing, but its ground truth is NavSatFix (metres about "
                "an unrecorded first fix); extract it again with this vprfuse so that its datum is recorded"
            )
        return None
    try:
        datum = (float(rec["lat_deg"]), float(rec["lon_deg"]), float(rec["alt_m"]))
    except (TypeError, KeyError, ValueError):
        raise DataError(
            f"{tr.source}: field 'metadata.gt_datum' must hold numbers lat_deg, lon_deg and alt_m, got {rec!r}"
        ) from None
    if not all(math.isfinite(v) for v in datum):
        raise DataError(f"{tr.source}: field 'metadata.gt_datum' must hold finite numbers, got {rec!r}")
    return datum


def same_datum(a: Datum, b: Datum) -> bool:
    """True where two datums are one frame (latitude and longitude within :data:`DATUM_MATCH_DEG`)."""
    return abs(a[0] - b[0]) <= DATUM_MATCH_DEG and abs(a[1] - b[1]) <= DATUM_MATCH_DEG


def reexpress_about(xyyaw: np.ndarray, old: Datum, new: Datum) -> np.ndarray:
    """Planar poses (east m, north m, yaw rad), shape (N, 3), about datum ``old`` as poses about ``new``.

    Positions go through WGS84 exactly (on the old datum's tangent plane, the height the planar pose lost; the
    horizontal error is below a millimetre for datums a few kilometres apart); each heading is re-measured over a
    1 m step, so the small turn between the two frames' north directions is kept.
    """
    a = np.asarray(xyyaw, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0:
        return a.copy()

    def move(east: np.ndarray, north: np.ndarray) -> np.ndarray:
        geo = local_enu_to_geodetic(east, north, old)
        return geodetic_to_local_enu(geo[:, 0], geo[:, 1], geo[:, 2], new)

    xy = move(a[:, 0], a[:, 1])
    ahead = move(a[:, 0] + _HEADING_STEP_M * np.cos(a[:, 2]), a[:, 1] + _HEADING_STEP_M * np.sin(a[:, 2]))
    yaw = np.arctan2(ahead[:, 1] - xy[:, 1], ahead[:, 0] - xy[:, 0])
    return np.column_stack([xy, yaw])


def _record(datum: Datum, source: str, **extra: Any) -> dict[str, Any]:
    return {"lat_deg": datum[0], "lon_deg": datum[1], "alt_m": datum[2], "source": source, **extra}


def share_ground_truth_frame(reference: Traverse, query: Traverse) -> Traverse:
    """The query with its ground truth in the reference's frame.

    A query whose geodetic ground truth is about another datum comes back re-expressed about the reference's
    (:func:`reexpress_about`; ``metadata["gt_datum"]`` then says ``source: "reference"`` and keeps the old one as
    ``was``); any other query comes back unchanged (the same object).

    Raises
    ------
    DataError
        One ground truth is geodetic (``NavSatFix``) and the other a pose type in a frame of its own, or a
        geodetic one has no recorded datum: they cannot share one frame.
    """
    if reference.gt_xyyaw is None or query.gt_xyyaw is None:
        return query
    ref_datum, qry_datum = datum_of(reference), datum_of(query)
    if ref_datum is None and qry_datum is None:
        return query
    if ref_datum is None or qry_datum is None:
        geo, other = (reference, query) if ref_datum is not None else (query, reference)
        kind = (_gt_type(other) or "poses").rsplit("/", 1)[-1]
        raise DataError(
            f"{query.source}: ground truth cannot share one frame with the reference {reference.source}: "
            f"{geo.source}'s is NavSatFix (metres about a GNSS datum), {other.source}'s is {kind} in a frame of its "
            "own; give both the same kind of ground truth topic"
        )
    if same_datum(ref_datum, qry_datum):
        return query
    meta = dict(query.metadata)
    meta["gt_datum"] = _record(
        ref_datum, "reference", was=_record(qry_datum, str(query.metadata["gt_datum"].get("source")))
    )
    return dataclasses.replace(query, gt_xyyaw=reexpress_about(query.gt_xyyaw, qry_datum, ref_datum), metadata=meta)
