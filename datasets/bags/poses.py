"""Planar pose series from one topic: collected message by message through the type's converter."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert import PoseConverter, get_converter, planar_covariance
from vprfuse.datasets.bags.msgtypes import GT_TYPES
from vprfuse.datasets.bags.reader import open_bag, resolve_topic
from vprfuse.datasets.bags.stamps import check_increasing, ns_to_seconds
from vprfuse.datasets.bags.stream import MessageStream

__all__ = ["PoseCollector", "PoseSeries", "read_poses"]


@dataclass
class PoseSeries:
    """Planar poses read from one topic (:func:`read_poses`).

    Attributes
    ----------
    times_s : ndarray, shape (N,)
        Stamps, s (header stamps; receive time where a stamp is zero).
    xyyaw : ndarray, shape (N, 3)
        x m, y m, yaw rad. For ``NavSatFix``: east and north metres about ``datum`` (ENU on WGS84) and the
        heading of travel (see :func:`read_poses`).
    covariance : ndarray, shape (N, 3, 3) or None
        The 6x6 pose covariance reduced to (x, y, yaw) rows/columns (m², m·rad, rad²); ``None`` for types without
        one (``PoseStamped``, ``NavSatFix``).
    msgtype : str
        The topic's message type.
    stamps_ns : ndarray, shape (N,), int64
        The same stamps in integer nanoseconds (exact).
    topic : str
    datum : (lat deg, lon deg, alt m) or None
        For a geodetic type (``NavSatFix``): the origin of the local frame; None for the others.
    """

    times_s: np.ndarray
    xyyaw: np.ndarray
    covariance: np.ndarray | None
    msgtype: str
    stamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    topic: str = ""
    datum: tuple[float, float, float] | None = None

    def __len__(self) -> int:
        return int(self.times_s.shape[0])


class PoseCollector:
    """Gathers the poses (and covariances) of one topic through its type's converter."""

    def __init__(self, topic: str, msgtype: str) -> None:
        conv = get_converter(msgtype)
        if not isinstance(conv, PoseConverter):
            raise TypeError(f"{msgtype} is not a pose type")
        self.topic = topic
        self.msgtype = msgtype
        self.converter = conv
        self.stamps: list[int] = []
        self.values: list[tuple[float, ...]] = []
        self.covs: list[np.ndarray] = []

    def add(self, msg: Any, stamp_ns: int) -> None:
        """Take one message (messages without a pose, such as a NavSatFix without a fix, are skipped)."""
        reading = self.converter.read(msg)
        if reading is None:
            return
        self.stamps.append(stamp_ns)
        self.values.append(reading.values)
        if reading.covariance is not None:
            self.covs.append(reading.covariance)

    def finish(self, path: Path, datum: tuple[float, float, float] | None = None) -> PoseSeries:
        """The series; stamps must be strictly increasing. ``datum`` (lat deg, lon deg, alt m): the origin a geodetic
        type's fixes become metres about (default its first fix); ignored by the other types."""
        stamps = np.array(self.stamps, dtype=np.int64)
        check_increasing(stamps, path, self.topic)
        values = np.array(self.values, dtype=np.float64)  # (N, k); each converter reshapes its own k
        cov3 = planar_covariance(np.array(self.covs)) if self.converter.has_covariance else None
        conv = self.converter
        if conv.datum_of is not None:  # a geodetic type: metres about the datum
            if datum is None:
                datum = conv.datum_of(values)
            else:
                lat, lon, alt = (float(v) for v in datum)
                datum = (lat, lon, alt)
            xyyaw = conv.to_xyyaw(values, datum)
        else:
            datum, xyyaw = None, conv.to_xyyaw(values)
        return PoseSeries(
            times_s=ns_to_seconds(stamps),
            xyyaw=xyyaw,
            covariance=cov3,
            msgtype=self.msgtype,
            stamps_ns=stamps,
            topic=self.topic,
            datum=datum,
        )


def read_poses(
    path: str | os.PathLike[str], topic: str, progress: bool = False, allow_partial: bool = False
) -> PoseSeries:
    """Every pose on one topic, with its covariance where the type has one.

    Parameters
    ----------
    path : path-like
        The bag.
    topic : str
        ``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped`` or
        ``sensor_msgs/NavSatFix``. NavSatFix fixes become east/north metres about the first valid fix (exact
        WGS84 ECEF -> ENU; altitude only enters the conversion), with yaw the direction of travel: the heading
        from each fix to the next, steps shorter than ``GNSS_MIN_STEP_M`` and the last fix inheriting the
        previous heading (leading ones the first heading); fixes with status NO_FIX or NaN position are skipped.
    progress : bool
        Show a tqdm bar.
    allow_partial : bool
        Keep what a damaged bag still holds (with a warning) instead of raising :class:`~vprfuse.errors.BagError`.

    Returns
    -------
    PoseSeries
        Stamps must be strictly increasing (else an error).
    """
    with open_bag(path) as bag:
        conns = resolve_topic(bag, topic, GT_TYPES, "pose")
        coll = PoseCollector(topic, conns[0].msgtype)
        for m in MessageStream(
            bag, conns, allow_partial=allow_partial, progress=f"poses {topic}" if progress else None
        ):
            coll.add(m.msg, m.stamp_ns)
        return coll.finish(bag.path)
