"""Bag logs in and out: ROS1 ``.bag``, ROS2 sqlite3 and ROS2 mcap, read and written with rosbags.

Reading always goes through :class:`rosbags.highlevel.AnyReader` with a default typestore (ROS2 bags recorded by
ROS carry no type definitions). A log becomes a :class:`Traverse` by the authors' frame sampling
(``ros_tools.rip_bag``, docs/paper.md §10): a row is emitted when an image stamp is more than ``1/rate``
after the last emitted row, holding the latest message of every other topic at or before that stamp; rows that lack
a required topic are dropped. The spacing test looks at image stamps alone, so a row later dropped for lacking a
topic still counts as emitted. Where the authors' code takes the latest message *since the previous row* (and drops
rows without one), this module takes the latest at or before the image: the two agree for topics faster than the
sampling rate, and a slower topic (AMCL at ~1.5 Hz) repeats its last value instead of emptying rows.

Stamps are header stamps in integer nanoseconds, falling back to the receive time where the header stamp is zero
(or the message has no header, as ``std_msgs/Float32MultiArray``). Sampling compares integer nanoseconds with a
tolerance of :data:`SAMPLE_TOLERANCE` (10 %) of the period, so a camera at the sampling rate keeps every frame (a
strict ``> 0.1`` test on float seconds drops about every other frame of a 10 Hz camera through rounding noise and
stamp jitter).

Images come out as ``uint8``: mono images as ``(H, W)``, colour images as BGR ``(H, W, 3)`` (OpenCV order; alpha is
dropped; 16-bit images keep their high byte, i.e. the full 16-bit range scaled linearly to 8 bits).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from tqdm import tqdm

from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import VprfuseError

__all__ = [
    "FORMATS",
    "IMAGE_FORMATS",
    "SAMPLE_TOLERANCE",
    "BagInfo",
    "BagMessage",
    "BagTopics",
    "PoseSeries",
    "TopicInfo",
    "inspect",
    "iter_messages",
    "ns_to_seconds",
    "read_poses",
    "read_traverse",
    "sample_indices",
    "seconds_to_ns",
    "write_bag",
]

FORMATS = ("ros1", "ros2-sqlite", "ros2-mcap")
IMAGE_FORMATS = ("raw", "compressed")

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
FLOAT32_ARRAY = "std_msgs/msg/Float32MultiArray"

IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
ODOM_TYPES = (ODOMETRY, POSE_COV_STAMPED, POSE_STAMPED)
GT_TYPES = (ODOMETRY, POSE_COV_STAMPED, POSE_STAMPED, NAVSATFIX)
DESCRIPTOR_TYPES = (FLOAT32_ARRAY,)

#: Sampling tolerance as a fraction of the period: at 10 Hz an image is taken when it is more than 90 ms after the
#: last emitted row. This keeps every frame of a camera at the sampling rate despite float noise and a few ms of
#: stamp jitter (the authors' strict "> 0.1 s" keeps about every other one), and still takes every second frame at
#: 20 Hz and every third at 30 Hz; the price is that a source between 10 and 11.1 Hz passes through unthinned.
SAMPLE_TOLERANCE = 0.1
#: Images decoded and described together when ``read_traverse`` computes descriptors.
DESCRIPTOR_BATCH = 256
#: NavSatFix heading: fix-to-fix steps shorter than this (m) inherit the previous heading.
GNSS_MIN_STEP_M = 0.05

_NS = 1_000_000_000
_GT_WORDS = (
    "ground_truth",
    "groundtruth",
    "gt",
    "true",
    "truth",
    "global",
    "gps",
    "gnss",
    "fix",
    "amcl",
    "map",
    "mocap",
    "vicon",
    "optitrack",
    "localization",
    "localisation",
    "slam",
)
_TOPIC_KEYS = ("image_topic", "odom_topic", "gt_topic", "descriptor_topic")

# encoding -> (channels, bytes per channel, channel order); "8UC3" is taken as BGR as cv_bridge does.
_RAW_ENCODINGS: dict[str, tuple[int, int, str]] = {
    "mono8": (1, 1, "mono"),
    "8UC1": (1, 1, "mono"),
    "mono16": (1, 2, "mono"),
    "16UC1": (1, 2, "mono"),
    "bgr8": (3, 1, "bgr"),
    "8UC3": (3, 1, "bgr"),
    "rgb8": (3, 1, "rgb"),
    "bgra8": (4, 1, "bgra"),
    "8UC4": (4, 1, "bgra"),
    "rgba8": (4, 1, "rgba"),
    "bgr16": (3, 2, "bgr"),
    "16UC3": (3, 2, "bgr"),
    "rgb16": (3, 2, "rgb"),
    "bgra16": (4, 2, "bgra"),
    "rgba16": (4, 2, "rgba"),
}
# channel order -> index that turns it into BGR
_TO_BGR = {"bgr": [0, 1, 2], "rgb": [2, 1, 0], "bgra": [0, 1, 2], "rgba": [2, 1, 0]}


def _has_word(name: str, words: Sequence[str]) -> float:
    """1.0 where a topic name has one of ``words`` as a ``/``/``_`` part (words over 3 letters: anywhere), else 0."""
    parts = [s for s in name.lower().replace("-", "_").replace("/", "_").split("_") if s]
    joined = name.lower()
    return 1.0 if any(w in parts or (len(w) > 3 and w in joined) for w in words) else 0.0


# ---------------------------------------------------------------------------------------------------------------
# small public types


@dataclass(frozen=True)
class BagTopics:
    """Topic names :func:`write_bag` writes; ``None`` leaves that stream out of the bag.

    Parameters
    ----------
    image : str or None
        Image topic (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``).
    odom : str
        Wheel odometry (``nav_msgs/Odometry``, frame ``odom``); required.
    gt : str or None
        Ground truth (``nav_msgs/Odometry``, frame ``map``).
    descriptor : str or None
        Precomputed descriptors (``std_msgs/Float32MultiArray``); left out by default.
    """

    image: str | None = "/camera/image_raw"
    odom: str = "/odom"
    gt: str | None = "/ground_truth/odom"
    descriptor: str | None = None


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: type, message count and receive-time rate.

    Attributes
    ----------
    name, msgtype : str
        Topic name and ROS2-style type name (``nav_msgs/msg/Odometry``).
    count : int
        Messages on the topic.
    rate_hz : float or None
        ``(count - 1) / (last - first)`` over receive times, Hz; ``None`` with fewer than two messages.
    first_s, last_s : float or None
        First and last receive times, s.
    """

    name: str
    msgtype: str
    count: int
    rate_hz: float | None
    first_s: float | None
    last_s: float | None

    @property
    def duration_s(self) -> float:
        """``last_s - first_s``, s (0 for fewer than two messages)."""
        return 0.0 if self.first_s is None or self.last_s is None else self.last_s - self.first_s


@dataclass(frozen=True)
class BagInfo:
    """What :func:`inspect` finds in a bag.

    Attributes
    ----------
    path : Path
        The bag (ROS1 file, ROS2 folder or ROS2 storage file).
    storage : str
        One of :data:`FORMATS`.
    message_count : int
    start_s, end_s, duration_s : float
        Receive times of the first and last message and their difference, s (0 for an empty bag).
    topics : dict[str, TopicInfo]
        By topic name, sorted.
    """

    path: Path
    storage: str
    message_count: int
    start_s: float
    end_s: float
    duration_s: float
    topics: dict[str, TopicInfo]

    def suggest_topics(self) -> dict[str, str | None]:
        """Propose topics for :func:`read_traverse` by message type and name.

        Returns
        -------
        dict
            Keys ``image_topic``, ``odom_topic``, ``gt_topic``, ``descriptor_topic`` (``None`` where nothing fits),
            so that ``read_traverse(path, **info.suggest_topics())`` works. Raw images are preferred to compressed
            ones and depth images avoided; odometry is an ``Odometry`` topic whose name does not look like ground
            truth; ground truth needs a name that looks like it (``ground_truth``, ``gt``, ``true``, ``amcl``,
            ``gps``, ...) or a ``NavSatFix`` type.
        """
        topics = list(self.topics.values())

        def best(cands: list[tuple[float, TopicInfo]]) -> str | None:
            if not cands:
                return None
            return min(cands, key=lambda c: (-c[0], -c[1].count, c[1].name))[1].name

        image = best(
            [
                (
                    (2.0 if t.msgtype == IMAGE else 0.0)
                    + _has_word(t.name, ("image", "camera", "cam", "rgb", "color", "colour"))
                    - 5.0 * _has_word(t.name, ("depth", "disparity", "ir")),
                    t,
                )
                for t in topics
                if t.msgtype in IMAGE_TYPES
            ]
        )
        odom = best(
            [
                (
                    (1.0 if t.msgtype == ODOMETRY else 0.0)
                    + 2.0 * _has_word(t.name, ("odom", "odometry"))
                    - 3.0 * _has_word(t.name, _GT_WORDS),
                    t,
                )
                for t in topics
                if t.msgtype in ODOM_TYPES
            ]
        )
        gt_cands = []
        for t in topics:
            if t.msgtype not in GT_TYPES or t.name == odom:
                continue
            score = 3.0 * _has_word(t.name, _GT_WORDS) + (2.0 if t.msgtype == NAVSATFIX else 0.0)
            if score > 0:
                gt_cands.append((score, t))
        desc = best(
            [
                (_has_word(t.name, ("desc", "descriptor", "descriptors", "vpr", "feature", "features")), t)
                for t in topics
                if t.msgtype in DESCRIPTOR_TYPES
            ]
        )
        return {"image_topic": image, "odom_topic": odom, "gt_topic": best(gt_cands), "descriptor_topic": desc}

    def __str__(self) -> str:
        rows = [("topic", "type", "count", "rate Hz")]
        for t in self.topics.values():
            rows.append((t.name, t.msgtype, str(t.count), "-" if t.rate_hz is None else f"{t.rate_hz:.2f}"))
        w = [max(len(r[i]) for r in rows) for i in range(4)]
        head = (
            f"{self.path}  ({self.storage}, {self.duration_s:.3f} s, {self.message_count} messages, "
            f"{len(self.topics)} topics)"
        )
        lines = [head]
        for r in rows:
            lines.append(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:>{w[2]}}  {r[3]:>{w[3]}}")
        return "\n".join(lines)


@dataclass
class PoseSeries:
    """Planar poses read from one topic (:func:`read_poses`).

    Attributes
    ----------
    times_s : ndarray, shape (N,)
        Stamps, s (header stamps; receive time where a stamp is zero).
    xyyaw : ndarray, shape (N, 3)
        x m, y m, yaw rad. For ``NavSatFix``: east and north metres about the first fix (ENU on WGS84) and the
        heading of travel (see :func:`read_poses`).
    covariance : ndarray, shape (N, 3, 3) or None
        The 6x6 pose covariance reduced to (x, y, yaw) rows/columns (m², m·rad, rad²); ``None`` for types without
        one (``PoseStamped``, ``NavSatFix``).
    msgtype : str
        The topic's message type.
    stamps_ns : ndarray, shape (N,), int64
        The same stamps in integer nanoseconds (exact).
    topic : str
    """

    times_s: np.ndarray
    xyyaw: np.ndarray
    covariance: np.ndarray | None
    msgtype: str
    stamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    topic: str = ""

    def __len__(self) -> int:
        return int(self.times_s.shape[0])


@dataclass(frozen=True)
class BagMessage:
    """One deserialised message (:func:`iter_messages`).

    ``recv_ns`` is the bag (receive) time, ``stamp_ns`` the header stamp or ``recv_ns`` where that is zero or
    absent; both integer nanoseconds. ``msg`` is the rosbags message dataclass.
    """

    topic: str
    msgtype: str
    recv_ns: int
    stamp_ns: int
    msg: Any


# ---------------------------------------------------------------------------------------------------------------
# time helpers


def seconds_to_ns(times_s: np.ndarray | Sequence[float]) -> np.ndarray:
    """Nearest integer nanoseconds of float seconds, exactly (no float64 rounding of ``t * 1e9``).

    Parameters
    ----------
    times_s : array_like, shape (N,)
        Seconds, finite and non-negative.

    Returns
    -------
    ndarray, shape (N,), int64
        ``round(t * 1e9)`` computed as whole seconds plus the rounded fraction, so that
        ``ns_to_seconds(seconds_to_ns(t)) == t`` bitwise for epoch-scale stamps.
    """
    t = np.asarray(times_s, dtype=np.float64)
    sec = np.floor(t)
    frac_ns = np.rint((t - sec) * 1e9)  # t - floor(t) is exact (Sterbenz) for t >= 1
    return sec.astype(np.int64) * _NS + frac_ns.astype(np.int64)


def ns_to_seconds(stamps_ns: np.ndarray | Sequence[int]) -> np.ndarray:
    """Float64 seconds of integer nanoseconds (whole seconds plus fraction, so no 2**53 precision loss).

    Parameters
    ----------
    stamps_ns : array_like, shape (N,), int

    Returns
    -------
    ndarray, shape (N,), float64
    """
    ns = np.asarray(stamps_ns, dtype=np.int64)
    return (ns // _NS).astype(np.float64) + (ns % _NS).astype(np.float64) / 1e9


# ---------------------------------------------------------------------------------------------------------------
# sampling


class _Sampler:
    """Online form of the authors' rate sampling over strictly increasing stamps (integer ns)."""

    def __init__(self, rate_hz: float | None) -> None:
        if rate_hz is None:
            self.threshold_ns: int | None = None
        else:
            period_ns = round(_NS / rate_hz)
            self.threshold_ns = period_ns - round(SAMPLE_TOLERANCE * period_ns)
        self.last_ns: int | None = None

    def accept(self, stamp_ns: int) -> bool:
        if self.threshold_ns is not None and self.last_ns is not None and stamp_ns - self.last_ns <= self.threshold_ns:
            return False
        self.last_ns = stamp_ns
        return True


def _check_rate(rate_hz: float | None) -> float | None:
    if rate_hz is None:
        return None
    try:
        r = float(rate_hz)
    except (TypeError, ValueError):
        raise VprfuseError(f"argument 'rate_hz': expected a positive number of Hz or None, got {rate_hz!r}") from None
    if not math.isfinite(r) or r <= 0:
        raise VprfuseError(f"argument 'rate_hz': expected a positive number of Hz or None, got {rate_hz!r}")
    return r


def sample_indices(stamps_ns: np.ndarray | Sequence[int], rate_hz: float | None = 10.0) -> np.ndarray:
    """Rows the authors' sampling keeps from strictly increasing stamps.

    A stamp is kept when it is more than ``(1 - SAMPLE_TOLERANCE) / rate_hz`` seconds after the last kept one
    (the first is always kept); ``rate_hz=None`` keeps every stamp.

    Parameters
    ----------
    stamps_ns : array_like, shape (N,), int
        Integer nanoseconds, strictly increasing.
    rate_hz : float or None
        Sampling rate, Hz.

    Returns
    -------
    ndarray, shape (M,), int64
        Indices into ``stamps_ns``.
    """
    s = np.asarray(stamps_ns, dtype=np.int64)
    _check_increasing(s, "<array>", "stamps_ns")
    sampler = _Sampler(_check_rate(rate_hz))
    return np.array([i for i, t in enumerate(s.tolist()) if sampler.accept(t)], dtype=np.int64)


def _check_increasing(stamps_ns: np.ndarray, path: Any, topic: str) -> None:
    if len(stamps_ns) > 1:
        d = np.diff(stamps_ns)
        if np.any(d <= 0):
            i = int(np.argmax(d <= 0)) + 1
            raise VprfuseError(
                f"{path}: topic {topic!r} field 'header.stamp' must be strictly increasing; message {i} has "
                f"{int(stamps_ns[i])} ns after {int(stamps_ns[i - 1])} ns (unsorted or duplicate stamps)"
            )


# ---------------------------------------------------------------------------------------------------------------
# opening bags


@lru_cache(maxsize=2)
def _typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _storage_of(path: Path) -> str:
    if path.is_dir():
        if any(path.glob("*.mcap")):
            return "ros2-mcap"
        return "ros2-sqlite"
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap":
        return "ros2-mcap"
    if path.suffix == ".db3":
        return "ros2-sqlite"
    raise VprfuseError(
        f"{path}: unrecognised bag; expected a ROS1 '.bag' file, a ROS2 bag folder (metadata.yaml) "
        f"or a ROS2 '.db3'/'.mcap' file"
    )


@contextmanager
def _open(path: str | os.PathLike[str]) -> Iterator[tuple[Any, Path, str]]:
    """Open a bag with AnyReader; every rosbags failure becomes one VprfuseError naming the file."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise VprfuseError(f"{p}: bag not found")
    storage = _storage_of(p)
    if p.is_dir() and not (p / "metadata.yaml").exists():
        raise VprfuseError(f"{p}: not a ROS2 bag folder; expected a 'metadata.yaml' in it")
    try:
        reader = AnyReader([p], default_typestore=_typestore(storage == "ros1"))
        reader.open()
    except Exception as exc:  # rosbags, apsw, mcap and OS errors alike
        detail = _one_line(exc)
        raise VprfuseError(f"{p}: cannot open bag ({detail}); expected an intact bag, truncated or corrupt?") from None
    try:
        yield reader, p, storage
    finally:
        try:
            reader.close()
        except Exception:  # closing a half-read corrupt bag must not mask the real error
            pass


def _raw_messages(reader: Any, path: Path, conns: list[Any], bar: tqdm | None = None) -> Iterator[tuple[Any, int, Any]]:
    """rosbags' message stream, with read errors (truncated chunks, bad sqlite pages) as VprfuseError."""
    if not conns:
        return
    gen = reader.messages(connections=conns)
    while True:
        try:
            item = next(gen)
        except StopIteration:
            return
        except Exception as exc:
            raise VprfuseError(
                f"{path}: bag is truncated or corrupt; cannot read messages ({_one_line(exc)})"
            ) from None
        if bar is not None:
            bar.update(1)
        yield item


def _deserialize(reader: Any, path: Path, raw: Any, conn: Any, index: int) -> Any:
    try:
        return reader.deserialize(raw, conn.msgtype)
    except Exception as exc:
        raise VprfuseError(
            f"{path}: topic {conn.topic!r} message {index} cannot be deserialised as {conn.msgtype} "
            f"({_one_line(exc)}); the bag is corrupt"
        ) from None


def _topic_list(reader: Any) -> str:
    items = sorted({(c.topic, c.msgtype) for c in reader.connections})
    return ", ".join(f"{t} ({m})" for t, m in items) or "none"


def _resolve(reader: Any, path: Path, topic: str, allowed: Sequence[str], role: str) -> list[Any]:
    if not isinstance(topic, str) or not topic:
        raise VprfuseError(f"argument '{role}_topic': expected a topic name, got {topic!r}")
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        raise VprfuseError(
            f"{path}: {role} topic {topic!r} not in the bag; expected one of its topics: {_topic_list(reader)}"
        )
    types = sorted({c.msgtype for c in conns})
    if any(t not in allowed for t in types):
        raise VprfuseError(
            f"{path}: {role} topic {topic!r} has type {', '.join(types)}; expected {' or '.join(allowed)}"
        )
    return conns


def _stamp_ns(msg: Any, recv_ns: int) -> int:
    header = getattr(msg, "header", None)
    if header is None:
        return int(recv_ns)
    ns = int(header.stamp.sec) * _NS + int(header.stamp.nanosec)
    return ns if ns != 0 else int(recv_ns)


# ---------------------------------------------------------------------------------------------------------------
# message contents


def _yaw(qx: np.ndarray, qy: np.ndarray, qz: np.ndarray, qw: np.ndarray) -> np.ndarray:
    """Yaw (rad, about z) of unit quaternions, ZYX convention."""
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


class _PoseCollector:
    """Gathers planar poses (and reduced covariances) from one topic."""

    def __init__(self, topic: str, msgtype: str) -> None:
        self.topic = topic
        self.msgtype = msgtype
        self.stamps: list[int] = []
        self.rows: list[tuple[float, ...]] = []
        self.covs: list[np.ndarray] = []

    def add(self, msg: Any, stamp_ns: int) -> None:
        if self.msgtype == NAVSATFIX:
            # NO_FIX (-1) and NaN fixes carry no position
            if int(msg.status.status) < 0 or not (math.isfinite(msg.latitude) and math.isfinite(msg.longitude)):
                return
            self.stamps.append(stamp_ns)
            self.rows.append((float(msg.latitude), float(msg.longitude), float(msg.altitude)))
            return
        if self.msgtype == POSE_STAMPED:
            pose, cov = msg.pose, None
        else:  # Odometry and PoseWithCovarianceStamped share pose.pose / pose.covariance
            pose, cov = msg.pose.pose, msg.pose.covariance
        p, q = pose.position, pose.orientation
        self.stamps.append(stamp_ns)
        self.rows.append((float(p.x), float(p.y), float(q.x), float(q.y), float(q.z), float(q.w)))
        if cov is not None:
            self.covs.append(np.asarray(cov, dtype=np.float64))

    def finish(self, path: Path) -> PoseSeries:
        stamps = np.array(self.stamps, dtype=np.int64)
        _check_increasing(stamps, path, self.topic)
        cov3 = None
        if self.msgtype == NAVSATFIX:
            a = np.array(self.rows, dtype=np.float64).reshape(-1, 3)
            xy = _geodetic_to_local_enu(a[:, 0], a[:, 1], a[:, 2])
            xyyaw = np.column_stack([xy, _heading_of_travel(xy)])
        else:
            a = np.array(self.rows, dtype=np.float64).reshape(-1, 6)
            xyyaw = np.column_stack([a[:, 0], a[:, 1], _yaw(a[:, 2], a[:, 3], a[:, 4], a[:, 5])])
            if self.msgtype != POSE_STAMPED:
                c = np.array(self.covs, dtype=np.float64).reshape(-1, 6, 6)
                keep = [0, 1, 5]  # x, y, rotation about z
                cov3 = c[:, keep][:, :, keep]
        return PoseSeries(
            times_s=ns_to_seconds(stamps),
            xyyaw=xyyaw,
            covariance=cov3,
            msgtype=self.msgtype,
            stamps_ns=stamps,
            topic=self.topic,
        )


def _geodetic_to_local_enu(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
    """East/north metres of WGS84 fixes about the first one (exact ECEF -> ENU; unknown altitudes taken as 0).

    Returns
    -------
    ndarray, shape (N, 2)
    """
    if len(lat_deg) == 0:
        return np.zeros((0, 2))
    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2.0 - f)
    h = np.where(np.isfinite(alt_m), alt_m, 0.0)
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = a / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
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


def _heading_of_travel(xy: np.ndarray) -> np.ndarray:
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


def _decode_image(msg: Any, msgtype: str, path: Path, topic: str, index: int) -> np.ndarray:
    """A message's image as uint8 mono (H, W) or BGR (H, W, 3)."""
    where = f"{path}: topic {topic!r} message {index}"
    if msgtype == COMPRESSED_IMAGE:
        buf = np.asarray(msg.data, dtype=np.uint8)
        try:
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        except cv2.error:
            img = None
        if img is None:
            raise VprfuseError(f"{where} field 'data': undecodable compressed image (format {msg.format!r})")
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
            raise VprfuseError(
                f"{where} field 'data': expected an 8/16-bit mono or colour image, got {img.dtype} {img.shape}"
            )
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[:, :, :3]  # BGRA -> BGR
        return np.ascontiguousarray(img)

    enc = str(msg.encoding)
    if enc not in _RAW_ENCODINGS:
        raise VprfuseError(f"{where} field 'encoding' is {enc!r}; expected one of {', '.join(_RAW_ENCODINGS)}")
    ch, nbytes, order = _RAW_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = w * ch * nbytes
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < row_bytes or data.size < h * step:
        raise VprfuseError(
            f"{where}: undecodable image; expected height*step = {h}*{step} >= {h * row_bytes} bytes with "
            f"step >= width*{ch * nbytes} = {row_bytes}, got {data.size} bytes"
        )
    rows = data[: h * step].reshape(h, step)[:, :row_bytes]
    if nbytes == 2:
        px = np.ascontiguousarray(rows).view(">u2" if msg.is_bigendian else "<u2")
        px = (px >> 8).astype(np.uint8)
    else:
        px = rows
    px = px.reshape(h, w, ch)
    img = px[:, :, 0] if order == "mono" else px[:, :, _TO_BGR[order]]
    return np.ascontiguousarray(img)


# ---------------------------------------------------------------------------------------------------------------
# public readers


def inspect(path: str | os.PathLike[str]) -> BagInfo:
    """Summarise a bag: topics with types, counts and rates, duration and storage format.

    Parameters
    ----------
    path : path-like
        ROS1 ``.bag``, ROS2 bag folder, or ROS2 ``.db3`` / ``.mcap`` file.

    Returns
    -------
    BagInfo
        ``print(info)`` gives a table; ``info.suggest_topics()`` proposes :func:`read_traverse` topics.
    """
    with _open(path) as (reader, p, storage):
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        counts: dict[str, int] = {}
        for conn, recv, _raw in _raw_messages(reader, p, list(reader.connections)):
            first.setdefault(conn.topic, recv)
            last[conn.topic] = recv
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        topics: dict[str, TopicInfo] = {}
        for name, info in sorted(reader.topics.items()):
            n = counts.get(name, 0)
            t0, t1 = first.get(name), last.get(name)
            rate = (n - 1) / ((t1 - t0) / 1e9) if n >= 2 and t1 > t0 else None
            topics[name] = TopicInfo(
                name=name,
                msgtype=str(info.msgtype),
                count=n,
                rate_hz=rate,
                first_s=None if t0 is None else t0 / 1e9,
                last_s=None if t1 is None else t1 / 1e9,
            )
        total = sum(counts.values())
        start = min(first.values()) if first else 0
        end = max(last.values()) if last else 0
        return BagInfo(
            path=p,
            storage=storage,
            message_count=total,
            start_s=start / 1e9,
            end_s=end / 1e9,
            duration_s=(end - start) / 1e9,
            topics=topics,
        )


def iter_messages(path: str | os.PathLike[str], topics: Sequence[str] | None = None) -> Iterator[BagMessage]:
    """Deserialised messages of a bag in receive-time order.

    Parameters
    ----------
    path : path-like
        Any bag :func:`inspect` reads.
    topics : sequence of str, optional
        Only these topics (each must exist); all topics when omitted.

    Yields
    ------
    BagMessage
    """
    with _open(path) as (reader, p, _storage):
        if topics is None:
            conns = list(reader.connections)
        else:
            conns = []
            for t in topics:
                conns += _resolve(reader, p, t, [c.msgtype for c in reader.connections], "requested")
        counts: dict[str, int] = {}
        for conn, recv, raw in _raw_messages(reader, p, conns):
            i = counts.get(conn.topic, 0)
            counts[conn.topic] = i + 1
            msg = _deserialize(reader, p, raw, conn, i)
            yield BagMessage(conn.topic, conn.msgtype, int(recv), _stamp_ns(msg, recv), msg)


def read_poses(path: str | os.PathLike[str], topic: str, progress: bool = False) -> PoseSeries:
    """Every pose on one topic, with its covariance where the type has one.

    Parameters
    ----------
    path : path-like
        The bag.
    topic : str
        ``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped`` or
        ``sensor_msgs/NavSatFix``. NavSatFix fixes become east/north metres about the first valid fix (exact
        WGS84 ECEF -> ENU; altitude only enters the conversion), with yaw the direction of travel: the heading
        from each fix to the next, steps shorter than :data:`GNSS_MIN_STEP_M` and the last fix inheriting the
        previous heading (leading ones the first heading); fixes with status NO_FIX or NaN position are skipped.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    PoseSeries
        Stamps must be strictly increasing (else :class:`VprfuseError`).
    """
    with _open(path) as (reader, p, _storage):
        conns = _resolve(reader, p, topic, GT_TYPES, "pose")
        coll = _PoseCollector(topic, conns[0].msgtype)
        bar = tqdm(total=sum(c.msgcount for c in conns), disable=not progress, desc=f"poses {topic}", unit="msg")
        with bar:
            for i, (conn, recv, raw) in enumerate(_raw_messages(reader, p, conns, bar)):
                msg = _deserialize(reader, p, raw, conn, i)
                coll.add(msg, _stamp_ns(msg, recv))
        return coll.finish(p)


def read_traverse(
    path: str | os.PathLike[str],
    image_topic: str | None,
    odom_topic: str,
    gt_topic: str | None = None,
    descriptor_topic: str | None = None,
    rate_hz: float | None = 10.0,
    descriptor: str | None = None,
    keep_images: bool | None = None,
    progress: bool = False,
) -> Traverse:
    """Read a bag log as a :class:`Traverse` by the authors' frame sampling (module docstring).

    Parameters
    ----------
    path : path-like
        ROS1 ``.bag``, ROS2 bag folder, or ROS2 ``.db3`` / ``.mcap`` file.
    image_topic : str or None
        ``sensor_msgs/Image`` or ``CompressedImage`` topic; rows are sampled on its stamps. ``None`` samples on the
        odometry stamps instead (a log without images; then no images or computed descriptors).
    odom_topic : str
        ``nav_msgs/Odometry`` (or ``PoseStamped`` / ``PoseWithCovarianceStamped``): ``odom_xyyaw``.
    gt_topic : str, optional
        Ground truth: ``Odometry``, ``PoseStamped``, ``PoseWithCovarianceStamped`` or ``NavSatFix`` (local ENU
        metres, yaw from travel; see :func:`read_poses`): ``gt_xyyaw``.
    descriptor_topic : str, optional
        Precomputed descriptors, ``std_msgs/Float32MultiArray`` (stamped by receive time, as it has no header).
    rate_hz : float or None
        Sampling rate, Hz (10 as the paper); ``None`` keeps every image.
    descriptor : str, optional
        A :mod:`vprfuse.datasets.descriptors` registry name ("hog", "sad"): images become descriptors, computed in
        batches of :data:`DESCRIPTOR_BATCH` while reading so that decoded images are not all held at once.
    keep_images : bool, optional
        Keep the decoded images; default True without ``descriptor``, False with it.
    progress : bool
        Show a tqdm bar over the messages read.

    Returns
    -------
    Traverse
        ``times_s`` are the sampled stamps as float64 seconds (:func:`ns_to_seconds`: the nearest double, so about
        0.24 µs resolution at epoch-scale stamps; a traverse written by :func:`write_bag` reads back bitwise).
        ``metadata``: ``source``, ``storage``, ``topics`` (role -> ``{"name", "type"}``), ``rate_hz``,
        ``descriptor`` (the registry name, or for a descriptor topic the label its writer stored, else the topic),
        ``sampled_on``, ``n_sampled`` and ``n_dropped`` (rows lacking a required topic).

    Raises
    ------
    VprfuseError
        Missing file, missing topic or one of the wrong type, corrupt or truncated bag, undecodable image, unsorted
        or duplicate stamps, inconsistent image sizes or descriptor lengths, or no row left.
    """
    rate = _check_rate(rate_hz)
    if descriptor is not None and descriptor_topic is not None:
        raise VprfuseError("arguments 'descriptor' and 'descriptor_topic': give one source of descriptors, not both")
    if image_topic is None and descriptor is not None:
        raise VprfuseError("argument 'descriptor': needs images to describe, but 'image_topic' is None")
    if keep_images is None:
        keep_images = descriptor is None and image_topic is not None
    if keep_images and image_topic is None:
        raise VprfuseError("argument 'keep_images': there are no images to keep when 'image_topic' is None")
    model = None
    if descriptor is not None:
        from vprfuse.datasets.descriptors import get_descriptor  # lazy: the descriptor stack is optional here

        model = get_descriptor(descriptor)

    with _open(path) as (reader, p, storage):
        roles: dict[str, list[Any]] = {}
        if image_topic is not None:
            roles["image"] = _resolve(reader, p, image_topic, IMAGE_TYPES, "image")
        roles["odom"] = _resolve(reader, p, odom_topic, ODOM_TYPES, "odom")
        if gt_topic is not None:
            roles["gt"] = _resolve(reader, p, gt_topic, GT_TYPES, "gt")
        if descriptor_topic is not None:
            roles["descriptor"] = _resolve(reader, p, descriptor_topic, DESCRIPTOR_TYPES, "descriptor")
        by_topic: dict[str, list[str]] = {}
        for role, conns in roles.items():
            by_topic.setdefault(conns[0].topic, []).append(role)
        all_conns = {id(c): c for conns in roles.values() for c in conns}
        conns = list(all_conns.values())

        odom = _PoseCollector(odom_topic, roles["odom"][0].msgtype)
        gt = _PoseCollector(gt_topic, roles["gt"][0].msgtype) if gt_topic is not None else None
        desc_stamps: list[int] = []
        desc_rows: list[np.ndarray] = []
        desc_label = ""
        sampler = _Sampler(rate)
        sample_role = "image" if image_topic is not None else "odom"
        row_ns: list[int] = []
        prev_sample_ns: int | None = None
        n_seen = {role: 0 for role in roles}
        batch: list[np.ndarray] = []
        kept_images: list[np.ndarray] = []
        computed: list[np.ndarray] = []
        shape: tuple[int, ...] | None = None

        def flush() -> None:
            if not batch:
                return
            stack = np.stack(batch)
            if model is not None:
                computed.append(np.asarray(model.compute(stack), dtype=np.float32))
            if keep_images:
                kept_images.append(stack)
            batch.clear()

        bar = tqdm(total=sum(c.msgcount for c in conns), disable=not progress, desc=f"reading {p.name}", unit="msg")
        with bar:
            for conn, recv, raw in _raw_messages(reader, p, conns, bar):
                topic_roles = by_topic[conn.topic]
                msg = _deserialize(reader, p, raw, conn, n_seen[topic_roles[0]])
                stamp = _stamp_ns(msg, recv)
                for role in topic_roles:
                    index = n_seen[role]
                    n_seen[role] += 1
                    if role == "odom":
                        odom.add(msg, stamp)
                    elif role == "gt":
                        gt.add(msg, stamp)  # type: ignore[union-attr]
                    elif role == "descriptor":
                        if not desc_rows:
                            dims = list(msg.layout.dim)
                            desc_label = str(dims[0].label) if dims else ""
                        desc_stamps.append(stamp)
                        desc_rows.append(np.array(msg.data, dtype=np.float32))
                    if role != sample_role:
                        continue
                    if prev_sample_ns is not None and stamp <= prev_sample_ns:
                        raise VprfuseError(
                            f"{p}: topic {conn.topic!r} field 'header.stamp' must be strictly increasing; message "
                            f"{index} has {stamp} ns after {prev_sample_ns} ns (unsorted or duplicate stamps)"
                        )
                    prev_sample_ns = stamp
                    if not sampler.accept(stamp):
                        continue
                    row_ns.append(stamp)
                    if role == "image" and (keep_images or model is not None):
                        img = _decode_image(msg, conn.msgtype, p, conn.topic, index)
                        if shape is None:
                            shape = img.shape
                        elif img.shape != shape:
                            raise VprfuseError(
                                f"{p}: topic {conn.topic!r} message {index} field 'data': image of shape "
                                f"{img.shape}, expected {shape} like the first sampled image"
                            )
                        batch.append(img)
                        if len(batch) >= DESCRIPTOR_BATCH:
                            flush()
            flush()

        sample_topic = image_topic if image_topic is not None else odom_topic
        if not row_ns:
            raise VprfuseError(f"{p}: topic {sample_topic!r} has no messages; expected at least one to sample rows on")
        rows = np.array(row_ns, dtype=np.int64)
        odom_series = odom.finish(p)
        keep = np.ones(len(rows), dtype=bool)
        lookups: dict[str, np.ndarray] = {}
        series_by_role: dict[str, np.ndarray] = {"odom": odom_series.stamps_ns}
        gt_series = gt.finish(p) if gt is not None else None
        if gt_series is not None:
            series_by_role["gt"] = gt_series.stamps_ns
        desc_arr: np.ndarray | None = None
        if descriptor_topic is not None:
            ds = np.array(desc_stamps, dtype=np.int64)
            _check_increasing(ds, p, descriptor_topic)
            lengths = {len(r) for r in desc_rows}
            if len(lengths) > 1:
                raise VprfuseError(
                    f"{p}: topic {descriptor_topic!r} field 'data': descriptors of lengths {sorted(lengths)}; "
                    f"expected one length"
                )
            desc_arr = np.stack(desc_rows) if desc_rows else np.zeros((0, 0), dtype=np.float32)
            series_by_role["descriptor"] = ds
        for role, stamps in series_by_role.items():
            idx = np.searchsorted(stamps, rows, side="right") - 1
            lookups[role] = idx
            keep &= idx >= 0
        if not keep.any():
            lacking = [r for r, idx in lookups.items() if not (idx >= 0).any()] or list(lookups)
            raise VprfuseError(
                f"{p}: none of the {len(rows)} sampled rows of {sample_topic!r} has a {'/'.join(lacking)} message "
                f"at or before it; expected those topics to overlap in time"
            )

        images = np.concatenate(kept_images)[keep] if keep_images and kept_images else None
        if model is not None:
            descriptors = np.concatenate(computed)[keep]
            desc_name: str | None = descriptor
        elif desc_arr is not None:
            descriptors = desc_arr[lookups["descriptor"][keep]]
            desc_name = desc_label or descriptor_topic
        else:
            descriptors, desc_name = None, None
        metadata: dict[str, Any] = {
            "source": str(p),
            "storage": storage,
            "topics": {role: {"name": conns[0].topic, "type": conns[0].msgtype} for role, conns in roles.items()},
            "rate_hz": rate,
            "descriptor": desc_name,
            "sampled_on": sample_role,
            "n_sampled": int(len(rows)),
            "n_dropped": int((~keep).sum()),
        }
        return Traverse(
            times_s=ns_to_seconds(rows[keep]),
            odom_xyyaw=odom_series.xyyaw[lookups["odom"][keep]],
            gt_xyyaw=None if gt_series is None else gt_series.xyyaw[lookups["gt"][keep]],
            descriptors=descriptors,
            images=images,
            metadata=metadata,
        )


# ---------------------------------------------------------------------------------------------------------------
# writing


class _MessageFactory:
    """Builds the messages write_bag needs with one typestore (ROS1 headers carry ``seq``)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = _typestore(ros1)
        self.t = self.ts.types
        self.zeros36 = np.zeros(36, dtype=np.float64)

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)

    def header(self, seq: int, stamp_ns: int, frame: str) -> Any:
        stamp = self.t["builtin_interfaces/msg/Time"](sec=int(stamp_ns // _NS), nanosec=int(stamp_ns % _NS))
        kw: dict[str, Any] = {"stamp": stamp, "frame_id": frame}
        if self.ros1:
            kw["seq"] = seq
        return self.t["std_msgs/msg/Header"](**kw)

    def odometry(self, seq: int, stamp_ns: int, frame: str, xyyaw: np.ndarray) -> Any:
        t = self.t
        x, y, yaw = (float(v) for v in xyyaw)
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return t[ODOMETRY](
            header=self.header(seq, stamp_ns, frame),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=self.zeros36),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=self.zeros36
            ),
        )

    def image(self, seq: int, stamp_ns: int, img: np.ndarray) -> Any:
        h, w = img.shape[:2]
        ch = 1 if img.ndim == 2 else 3
        return self.t[IMAGE](
            header=self.header(seq, stamp_ns, "camera"),
            height=h,
            width=w,
            encoding="mono8" if ch == 1 else "bgr8",
            is_bigendian=0,
            step=w * ch,
            data=np.ascontiguousarray(img, dtype=np.uint8).reshape(-1),
        )

    def compressed(self, seq: int, stamp_ns: int, img: np.ndarray) -> Any:
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 mono/BGR image
            raise VprfuseError(f"image {seq}: OpenCV could not PNG-encode an image of shape {img.shape}")
        fmt = "mono8; png compressed" if img.ndim == 2 else "bgr8; png compressed bgr8"
        return self.t[COMPRESSED_IMAGE](
            header=self.header(seq, stamp_ns, "camera"), format=fmt, data=buf.reshape(-1).astype(np.uint8)
        )

    def descriptor(self, vec: np.ndarray, label: str) -> Any:
        t = self.t
        d = int(vec.shape[0])
        layout = t["std_msgs/msg/MultiArrayLayout"](
            dim=[t["std_msgs/msg/MultiArrayDimension"](label=label, size=d, stride=d)], data_offset=0
        )
        return t[FLOAT32_ARRAY](layout=layout, data=np.ascontiguousarray(vec, dtype=np.float32))


def write_bag(
    traverse: Traverse,
    path: str | os.PathLike[str],
    format: Literal["ros1", "ros2-sqlite", "ros2-mcap"] = "ros1",
    topics: BagTopics = BagTopics(),  # noqa: B008 - frozen dataclass, immutable default
    image_format: Literal["raw", "compressed"] = "raw",
    overwrite: bool = False,
    progress: bool = False,
) -> Path:
    """Write a traverse as a real bag log that :func:`read_traverse` reads back unchanged.

    One message per row on each stream, all stamped (header and receive time) with ``times_s`` in integer
    nanoseconds (:func:`seconds_to_ns`): images as ``sensor_msgs/Image`` ``mono8``/``bgr8`` or, with
    ``image_format="compressed"``, ``sensor_msgs/CompressedImage`` PNG (lossless); odometry and ground truth as
    ``nav_msgs/Odometry`` (frames ``odom`` and ``map``, child ``base_link``, zero covariance and twist);
    descriptors as ``std_msgs/Float32MultiArray`` (float32; ``layout.dim[0].label`` holds
    ``metadata["descriptor"]``). A stream whose topic is ``None`` in ``topics``, or that the traverse lacks, is left
    out.

    Parameters
    ----------
    traverse : Traverse
    path : path-like
        ``.bag`` file for ``"ros1"``; a folder (not ending in ``.bag``) for ``"ros2-sqlite"`` / ``"ros2-mcap"``.
    format : {"ros1", "ros2-sqlite", "ros2-mcap"}
    topics : BagTopics
    image_format : {"raw", "compressed"}
    overwrite : bool
        Replace an existing ``path``; otherwise an existing path is an :class:`VprfuseError`.
    progress : bool
        Show a tqdm bar over rows.

    Returns
    -------
    Path
        ``path``. The bag is written under a temporary sibling folder and renamed into place at the end, so an
        interrupted write leaves nothing at ``path``.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    if not isinstance(traverse, Traverse):
        raise VprfuseError(f"argument 'traverse': expected a Traverse, got {type(traverse).__name__}")
    traverse.validate()
    if format not in FORMATS:
        raise VprfuseError(f"argument 'format': expected one of {', '.join(FORMATS)}, got {format!r}")
    if image_format not in IMAGE_FORMATS:
        raise VprfuseError(f"argument 'image_format': expected one of {', '.join(IMAGE_FORMATS)}, got {image_format!r}")
    if not isinstance(topics, BagTopics):
        raise VprfuseError(f"argument 'topics': expected a BagTopics, got {type(topics).__name__}")
    if not isinstance(topics.odom, str) or not topics.odom:
        raise VprfuseError("argument 'topics': field 'odom' must be a topic name; odometry is always written")
    p = Path(path)
    if format == "ros1" and p.suffix != ".bag":
        raise VprfuseError(f"{p}: a ROS1 bag needs a '.bag' file name (readers tell ROS1 from ROS2 by it)")
    if format != "ros1" and p.suffix == ".bag":
        raise VprfuseError(f"{p}: a ROS2 bag is a folder; expected a name not ending in '.bag'")
    if (p.exists() or p.is_symlink()) and not overwrite:
        raise VprfuseError(f"{p}: already exists; pass overwrite=True to replace it")

    t_s = traverse.times_s
    if len(t_s) and (t_s[0] < 0 or t_s[-1] >= 2**31):
        raise VprfuseError(f"{traverse.source}: field 'times_s' must lie in [0, 2**31) s for ROS stamps")
    stamps = seconds_to_ns(t_s).tolist()
    streams: list[tuple[str, str, str]] = []  # (role, topic, msgtype)
    if topics.image is not None and traverse.images is not None:
        im = traverse.images
        if not (im.ndim == 3 or (im.ndim == 4 and im.shape[3] == 3)):
            raise VprfuseError(
                f"{traverse.source}: field 'images' must be mono (N,H,W) or BGR (N,H,W,3), got {im.shape}"
            )
        streams.append(("image", topics.image, COMPRESSED_IMAGE if image_format == "compressed" else IMAGE))
    streams.append(("odom", topics.odom, ODOMETRY))
    if topics.gt is not None and traverse.gt_xyyaw is not None:
        streams.append(("gt", topics.gt, ODOMETRY))
    if topics.descriptor is not None and traverse.descriptors is not None:
        streams.append(("descriptor", topics.descriptor, FLOAT32_ARRAY))
    names = [s[1] for s in streams]
    if len(set(names)) != len(names):
        raise VprfuseError(f"argument 'topics': streams must have distinct topics, got {names}")
    label = str(traverse.metadata.get("descriptor") or "")

    ros1 = format == "ros1"
    fac = _MessageFactory(ros1)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent))
    target = tmp / p.name
    try:
        if ros1:
            writer: Any = Writer1(target)
        else:
            plugin = StoragePlugin.MCAP if format == "ros2-mcap" else StoragePlugin.SQLITE3
            writer = Writer2(target, version=9, storage_plugin=plugin)
        with writer:
            conns = {role: writer.add_connection(topic, mt, typestore=fac.ts) for role, topic, mt in streams}
            types = {role: mt for role, _topic, mt in streams}
            for i in tqdm(range(len(stamps)), disable=not progress, desc=f"writing {p.name}", unit="row"):
                ns = stamps[i]
                for role in conns:
                    if role == "image":
                        img = traverse.images[i]  # type: ignore[index]
                        make = fac.compressed if image_format == "compressed" else fac.image
                        msg = make(i, ns, img)
                    elif role == "odom":
                        msg = fac.odometry(i, ns, "odom", traverse.odom_xyyaw[i])
                    elif role == "gt":
                        msg = fac.odometry(i, ns, "map", traverse.gt_xyyaw[i])  # type: ignore[index]
                    else:
                        msg = fac.descriptor(traverse.descriptors[i], label)  # type: ignore[index]
                    writer.write(conns[role], ns, fac.serialize(msg, types[role]))
        if p.exists() or p.is_symlink():
            old = tmp / ".replaced"
            os.rename(p, old)
        os.rename(target, p)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return p
