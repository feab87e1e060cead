"""A bag log as a :class:`~vprfuse.datasets.traverse.Traverse`: resolve the topics, stream the messages once,
sample rows on the image stamps, associate every other stream with each row, and assemble.

Rows follow the authors' frame sampling (``ros_tools.rip_bag``, docs/paper.md §10): a row is emitted when an
image stamp is more than ``1/rate`` after the last emitted row (less :data:`SAMPLE_TOLERANCE`). A row's odometry
and ground truth come from messages within ``max_age`` of its stamp (:func:`~vprfuse.datasets.bags.sampling.associate`:
interpolated between the neighbours where both are that close, else the nearer one); a descriptor topic gives the
latest message at or before the row. Rows before a required topic's first message are dropped. A row after it with
no odometry or ground-truth message within ``max_age`` lies in a *gap* of that topic: a
:class:`~vprfuse.errors.BagError` naming the topic, the row's stamp and the gap, or with ``allow_gaps`` the row is
left out and counted (``metadata["gaps"]``): the odometry step across a gap then spans its whole length (its noise
grows with the distance), and no frame is scored against a ground truth that had stopped. The spacing test looks
at image stamps alone, so a row later dropped still counts as emitted. Where the authors' code takes the latest
message *since the previous row* (and drops rows without one), this takes messages near the image: the two agree for
topics faster than the sampling rate, and a slower topic (AMCL at ~1.5 Hz) gives the nearer of its messages instead
of emptying rows.

Stamps are header stamps in integer nanoseconds, falling back to the receive time where the header stamp is zero
(or the message has no header, as ``std_msgs/Float32MultiArray``).

One module, over 500 lines, because it is one streaming pass over a bag: the topic resolution, sampling and
association share that pass's state.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert import ArrayConverter, ImageConverter, get_converter
from vprfuse.datasets.bags.damage import PartialRead
from vprfuse.datasets.bags.motion import (
    MAX_SPEED_MPS,
    MAX_YAW_RATE_RPS,
    check_motion,
    check_motion_limits,
    check_row_motion,
)
from vprfuse.datasets.bags.msgtypes import DESCRIPTOR_TYPES, GT_TYPES, IMAGE_TYPES, ODOM_TYPES
from vprfuse.datasets.bags.poses import PoseCollector, PoseSeries
from vprfuse.datasets.bags.reader import OpenBag, open_bag, resolve_topics
from vprfuse.datasets.bags.sampling import (
    MAX_AGE_S,
    SAMPLE_TOLERANCE,
    Association,
    Sampler,
    associate,
    check_max_age,
    check_rate,
    interpolate_poses,
)
from vprfuse.datasets.bags.stamps import NS, check_increasing, ns_to_seconds
from vprfuse.datasets.bags.stream import MessageStream
from vprfuse.datasets.traverse import Traverse, covariance_problem
from vprfuse.errors import BagError, ConfigError, DataError

__all__ = ["DESCRIPTOR_BATCH", "MAX_AGE_S", "SAMPLE_TOLERANCE", "read_traverse"]

#: Images decoded and described together when ``read_traverse`` computes descriptors.
DESCRIPTOR_BATCH = 256


# ---------------------------------------------------------------------------------------------------------------
# step 1: what is asked


@dataclass(frozen=True)
class _Request:
    topics: dict[str, str]  # role -> topic, for the roles asked for
    rate_hz: float | None
    model: Any  # an ImageDescriptor or None
    descriptor: str | None
    keep_images: bool
    read_covariance: bool
    max_speed: float
    max_yaw_rate: float
    max_age_s: float = MAX_AGE_S
    allow_gaps: bool = False

    @property
    def sample_role(self) -> str:
        return "image" if "image" in self.topics else "odom"


def _request(
    image_topic: str | None,
    odom_topic: str,
    gt_topic: str | None,
    descriptor_topic: str | None,
    rate_hz: float | None,
    descriptor: str | None,
    keep_images: bool | None,
    read_covariance: bool,
    max_speed: float | None,
    max_yaw_rate: float | None,
    max_age: float = MAX_AGE_S,
    allow_gaps: bool = False,
) -> _Request:
    rate = check_rate(rate_hz)
    limits = check_motion_limits(max_speed, max_yaw_rate)
    age = check_max_age(max_age)
    if odom_topic is not None and odom_topic == gt_topic:
        raise ConfigError(
            f"arguments 'odom_topic' and 'gt_topic' are both {odom_topic!r}: the odometry would be scored as its own "
            "ground truth; give the ground-truth topic"
        )
    if descriptor is not None and descriptor_topic is not None:
        raise ConfigError("arguments 'descriptor' and 'descriptor_topic': give one source of descriptors, not both")
    if image_topic is None and descriptor is not None:
        raise ConfigError("argument 'descriptor': needs images to describe, but 'image_topic' is None")
    if keep_images is None:
        keep_images = descriptor is None and image_topic is not None
    if keep_images and image_topic is None:
        raise ConfigError("argument 'keep_images': there are no images to keep when 'image_topic' is None")
    model = None
    if descriptor is not None:
        from vprfuse.datasets.descriptors import get_descriptor  # lazy: the descriptor stack is optional here

        model = get_descriptor(descriptor)
    topics = {"image": image_topic, "odom": odom_topic, "gt": gt_topic, "descriptor": descriptor_topic}
    asked = {r: t for r, t in topics.items() if t is not None}
    return _Request(
        asked, rate, model, descriptor, bool(keep_images), bool(read_covariance), *limits, age, bool(allow_gaps)
    )


_ALLOWED = {"image": IMAGE_TYPES, "odom": ODOM_TYPES, "gt": GT_TYPES, "descriptor": DESCRIPTOR_TYPES}


def _resolve_roles(bag: OpenBag, req: _Request) -> dict[str, list[Any]]:
    """role -> connections, each topic checked to exist with an allowed type (every wrong one in one error)."""
    return resolve_topics(bag, {role: (topic, _ALLOWED[role]) for role, topic in req.topics.items()})


# ---------------------------------------------------------------------------------------------------------------
# step 2: what each stream collects while the messages go by


class _RowSampler:
    """Rows on the sampled stream: strictly increasing stamps, thinned to the sampling rate."""

    def __init__(self, path: Path, rate_hz: float | None) -> None:
        self.path = path
        self.sampler = Sampler(rate_hz)
        self.prev_ns: int | None = None
        self.rows_ns: list[int] = []

    def take(self, topic: str, index: int, stamp_ns: int) -> bool:
        """Whether message ``index`` (stamp ``stamp_ns``) becomes a row."""
        if self.prev_ns is not None and stamp_ns <= self.prev_ns:
            raise DataError(
                f"{self.path}: topic {topic!r} field 'header.stamp' must be strictly increasing; message "
                f"{index} has {stamp_ns} ns after {self.prev_ns} ns (unsorted or duplicate stamps)"
            )
        self.prev_ns = stamp_ns
        if not self.sampler.accept(stamp_ns):
            return False
        self.rows_ns.append(stamp_ns)
        return True


class _Images:
    """Images of the sampled rows: decoded, checked to share one shape, described in batches and/or kept."""

    def __init__(self, path: Path, topic: str, msgtype: str, model: Any, keep: bool) -> None:
        conv = get_converter(msgtype)
        assert isinstance(conv, ImageConverter)
        self.path, self.topic, self.converter = path, topic, conv
        self.model, self.keep = model, keep
        self.shape: tuple[int, ...] | None = None
        self.batch: list[np.ndarray] = []
        self.kept: list[np.ndarray] = []
        self.computed: list[np.ndarray] = []

    @property
    def needed(self) -> bool:
        return self.keep or self.model is not None

    def add(self, msg: Any, index: int) -> None:
        img = self.converter.read(msg, f"{self.path}: topic {self.topic!r} message {index}")
        if self.shape is None:
            self.shape = img.shape
        elif img.shape != self.shape:
            raise DataError(
                f"{self.path}: topic {self.topic!r} message {index} field 'data': image of shape "
                f"{img.shape}, expected {self.shape} like the first sampled image"
            )
        self.batch.append(img)
        if len(self.batch) >= DESCRIPTOR_BATCH:
            self.flush()

    def flush(self) -> None:
        if not self.batch:
            return
        stack = np.stack(self.batch)
        if self.model is not None:
            self.computed.append(np.asarray(self.model.compute(stack), dtype=np.float32))
        if self.keep:
            self.kept.append(stack)
        self.batch.clear()


class _Descriptors:
    """Precomputed descriptors from a ``Float32MultiArray`` topic, every message."""

    def __init__(self, topic: str, msgtype: str) -> None:
        conv = get_converter(msgtype)
        assert isinstance(conv, ArrayConverter)
        self.topic, self.converter = topic, conv
        self.stamps: list[int] = []
        self.rows: list[np.ndarray] = []
        self.label = ""

    def add(self, msg: Any, stamp_ns: int) -> None:
        vec, label = self.converter.read(msg)
        if not self.rows:
            self.label = label
        self.stamps.append(stamp_ns)
        self.rows.append(vec)

    def finish(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (N,) and descriptors (N, d); one length for all, stamps strictly increasing."""
        ds = np.array(self.stamps, dtype=np.int64)
        check_increasing(ds, path, self.topic)
        lengths = {len(r) for r in self.rows}
        if len(lengths) > 1:
            raise DataError(
                f"{path}: topic {self.topic!r} field 'data': descriptors of lengths {sorted(lengths)}; "
                f"expected one length"
            )
        if not self.rows:
            return ds, np.zeros((0, 0), dtype=np.float32)
        from vprfuse.datasets.descriptors import normalise_rows  # lazy, as get_descriptor above

        return ds, normalise_rows(np.stack(self.rows), path, f"topic {self.topic!r} field 'data' message")


class _Streams:
    """Everything collected in one pass over the bag."""

    def __init__(self, bag: OpenBag, req: _Request, roles: dict[str, list[Any]]) -> None:
        p = bag.path
        self.req = req
        self.rows = _RowSampler(p, req.rate_hz)
        self.poses = {r: PoseCollector(req.topics[r], roles[r][0].msgtype) for r in ("odom", "gt") if r in roles}
        self.images = (
            _Images(p, req.topics["image"], roles["image"][0].msgtype, req.model, req.keep_images)
            if "image" in roles
            else None
        )
        self.descriptors = (
            _Descriptors(req.topics["descriptor"], roles["descriptor"][0].msgtype) if "descriptor" in roles else None
        )

    def take(self, role: str, topic: str, index: int, msg: Any, stamp_ns: int) -> None:
        if role in self.poses:
            self.poses[role].add(msg, stamp_ns)
        elif role == "descriptor":
            self.descriptors.add(msg, stamp_ns)  # type: ignore[union-attr]
        if role != self.req.sample_role or not self.rows.take(topic, index, stamp_ns):
            return
        if role == "image" and self.images.needed:  # type: ignore[union-attr]
            self.images.add(msg, index)  # type: ignore[union-attr]


def _read_stream(
    bag: OpenBag, roles: dict[str, list[Any]], streams: _Streams, progress: bool, allow_partial: bool
) -> PartialRead | None:
    """One pass over the messages of the roles' topics (a topic may serve several roles); what a partial read lost."""
    by_topic: dict[str, list[str]] = {}
    for role, conns in roles.items():
        by_topic.setdefault(conns[0].topic, []).append(role)
    conns = list({id(c): c for cs in roles.values() for c in cs}.values())
    stream = MessageStream(bag, conns, allow_partial, progress=f"reading {bag.path.name}" if progress else None)
    for m in stream:
        for role in by_topic[m.topic]:
            streams.take(role, m.topic, m.index, m.msg, m.stamp_ns)
    if streams.images is not None:
        streams.images.flush()
    return stream.partial


# ---------------------------------------------------------------------------------------------------------------
# step 3: rows and the latest message of every stream at or before each


def _associate(
    path: Path, rows: np.ndarray, series: dict[str, np.ndarray], sample_topic: str, max_age_s: float
) -> tuple[np.ndarray, dict[str, Association]]:
    """Each stream's association with the rows (poses within ``max_age_s``; descriptors the latest at or before)
    and which rows have every stream."""
    keep = np.ones(len(rows), dtype=bool)
    lookups: dict[str, Association] = {}
    for role, stamps in series.items():
        lookups[role] = associate(rows, stamps, math.inf if role == "descriptor" else max_age_s * NS)
        keep &= lookups[role].ok | lookups[role].gap  # gaps are refused or counted by the caller
    if not keep.any():
        lacking = [r for r, a in lookups.items() if a.leading.all()] or list(lookups)
        raise DataError(
            f"{path}: none of the {len(rows)} sampled rows of {sample_topic!r} has a {'/'.join(lacking)} message "
            f"at or before it; expected those topics to overlap in time"
        )
    return keep, lookups


def _gaps(
    path: Path, req: _Request, rows: np.ndarray, keep: np.ndarray, lookups: dict[str, Association], series: dict
) -> dict[str, Any]:
    """Refuse the rows in a gap of the odometry or ground truth, or (``allow_gaps``) count them; ``keep`` updated."""
    found: dict[str, Any] = {}
    for role in ("odom", "gt"):
        if role not in lookups:
            continue
        gap = lookups[role].gap & keep
        if not gap.any():
            continue
        stamps, topic = series[role], req.topics[role]
        i = int(np.flatnonzero(gap)[0])
        b = int(np.searchsorted(stamps, rows[i], side="right") - 1)
        if b + 1 < len(stamps):
            span = f"its messages jump from {stamps[b] / NS:.3f} s to {stamps[b + 1] / NS:.3f} s, a gap of "
            span += f"{(stamps[b + 1] - stamps[b]) / NS:.3f} s"
        else:
            span = f"its last message is at {stamps[b] / NS:.3f} s, {(rows[i] - stamps[b]) / NS:.3f} s before"
        if not req.allow_gaps:
            raise BagError(
                f"{path}: topic {topic!r} has no message within {req.max_age_s:g} s of the frame at stamp "
                f"{rows[i] / NS:.9f} s ({span}; {int(gap.sum())} frame(s) affected); allow_gaps (--allow-gaps) leaves "
                "such frames out and counts them, or raise max_age"
            )
        found[role] = {"topic": topic, "frames": int(gap.sum()), "first_stamp_s": float(rows[i] / NS)}
        keep &= ~gap
    if not keep.any():
        raise BagError(f"{path}: every sampled row lies in a gap of the odometry or ground truth; nothing is left")
    return found


# ---------------------------------------------------------------------------------------------------------------
# the reader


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
    read_covariance: bool = True,
    allow_partial: bool = False,
    max_speed: float | None = MAX_SPEED_MPS,
    max_yaw_rate: float | None = MAX_YAW_RATE_RPS,
    max_age: float = MAX_AGE_S,
    allow_gaps: bool = False,
    datum: tuple[float, float, float] | None = None,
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
        metres, yaw from travel; see ``read_poses``): ``gt_xyyaw``.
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
    read_covariance : bool
        Fill ``odom_covariance`` from the odometry's pose covariance (``Odometry``, ``PoseWithCovarianceStamped``)
        unless it is zero in every message; False leaves it None (for a log whose covariance is not a pose
        covariance).
    allow_partial : bool
        Keep what a damaged bag still holds instead of raising :class:`~vprfuse.errors.BagError`: rows are sampled
        from the messages that could be read, a :class:`~vprfuse.datasets.bags.damage.PartialReadWarning` says
        what was lost, and so does ``metadata["partial_read"]``.
    max_speed : float or None
        m/s (default :data:`~vprfuse.datasets.bags.motion.MAX_SPEED_MPS`); an odometry message that moves faster
        from the previous one is a :class:`~vprfuse.errors.DataError` naming it and its stamp (a glitch or a reset
        of the odometry frame: split the log there, see :mod:`vprfuse.datasets.bags.motion`). ``None`` or ``inf``:
        no limit.
    max_yaw_rate : float or None
        rad/s (default :data:`~vprfuse.datasets.bags.motion.MAX_YAW_RATE_RPS`), the same for the heading. Both are
        also checked between consecutive rows, over the time between the samples the rows got.
    max_age : float
        s (default :data:`~vprfuse.datasets.bags.sampling.MAX_AGE_S`): a row's odometry and ground truth come from
        messages at most this far from its stamp (module docstring); ``inf``: any age.
    allow_gaps : bool
        Leave out (and count in ``metadata["gaps"]``) the rows with no odometry or ground-truth message within
        ``max_age`` instead of raising :class:`~vprfuse.errors.BagError`.
    datum : (lat deg, lon deg, alt m), optional
        A ``NavSatFix`` ground truth becomes metres about this origin (default the log's first fix); give the
        reference's (``metadata["gt_datum"]``) so that its query shares the reference's frame. Recorded as
        ``metadata["gt_datum"]`` (``lat_deg``, ``lon_deg``, ``alt_m``, ``source``: ``"first fix"`` or ``"given"``).

    Returns
    -------
    Traverse
        ``times_s`` are the sampled stamps as float64 seconds (``ns_to_seconds``: the nearest double, so about
        0.24 µs resolution at epoch-scale stamps; a traverse written by ``write_bag`` reads back bitwise).
        ``metadata``: ``source``, ``storage``, ``topics`` (role -> ``{"name", "type"}``), ``rate_hz``,
        ``descriptor`` (the registry name, or for a descriptor topic the label its writer stored, else the topic),
        ``sampled_on``, ``n_sampled``, ``n_dropped`` (rows lacking a required topic, gaps included),
        ``max_age_s``, ``gaps`` (role -> ``{"topic", "frames", "first_stamp_s"}`` of the rows left out in gaps),
        ``n_gap_frames``, ``max_speed``, ``max_yaw_rate`` and ``partial_read`` (None,
        or ``{"message", "topics": {topic: {"expected", "read"}}}`` after a partial read). ``odom_covariance`` is
        the (x, y, yaw) block of the odometry message at each row.

    Raises
    ------
    BagError
        Missing file, missing topic or one of the wrong type, corrupt, truncated or damaged bag; a gap of the
        odometry or ground truth (without ``allow_gaps``).
    DataError
        Implausible odometry (a step over ``max_speed`` or ``max_yaw_rate``), undecodable image, unsorted or
        duplicate stamps, inconsistent image sizes or descriptor lengths, or no row left.
    ConfigError
        A bad argument value, or the same topic for odometry and ground truth.
    """
    req = _request(
        image_topic,
        odom_topic,
        gt_topic,
        descriptor_topic,
        rate_hz,
        descriptor,
        keep_images,
        read_covariance,
        max_speed,
        max_yaw_rate,
        max_age,
        allow_gaps,
    )
    with open_bag(path) as bag:
        roles = _resolve_roles(bag, req)
        streams = _Streams(bag, req, roles)
        partial = _read_stream(bag, roles, streams, progress, allow_partial)
        tr = _assemble(bag, req, roles, streams, datum)
        tr.metadata["partial_read"] = None if partial is None else partial.as_metadata()
        return tr


def _assemble(
    bag: OpenBag, req: _Request, roles: dict[str, list[Any]], streams: _Streams, datum: tuple | None = None
) -> Traverse:
    """The traverse from what one pass collected: rows that have every stream, each stream at its row."""
    p = bag.path
    sample_topic = req.topics[req.sample_role]
    if not streams.rows.rows_ns:
        raise BagError(f"{p}: topic {sample_topic!r} has no messages; expected at least one to sample rows on")
    rows = np.array(streams.rows.rows_ns, dtype=np.int64)
    pose_series: dict[str, PoseSeries] = {
        role: coll.finish(p, datum if role == "gt" else None) for role, coll in streams.poses.items()
    }
    check_motion(p, pose_series["odom"], req.max_speed, req.max_yaw_rate)
    series = {role: s.stamps_ns for role, s in pose_series.items()}
    desc_arr: np.ndarray | None = None
    if streams.descriptors is not None:
        series["descriptor"], desc_arr = streams.descriptors.finish(p)
    keep, lookups = _associate(p, rows, series, sample_topic, req.max_age_s)
    gaps = _gaps(p, req, rows, keep, lookups, series)

    im = streams.images
    images = np.concatenate(im.kept)[keep] if im is not None and im.keep and im.kept else None
    if req.model is not None:
        descriptors = np.concatenate(im.computed)[keep]  # type: ignore[union-attr]
        desc_name: str | None = req.descriptor
    elif desc_arr is not None:
        descriptors = desc_arr[lookups["descriptor"].before[keep]]
        desc_name = streams.descriptors.label or req.topics["descriptor"]  # type: ignore[union-attr]
    else:
        descriptors, desc_name = None, None
    gt = pose_series.get("gt")
    odom_cov = _odometry_covariance(p, req.topics["odom"], pose_series["odom"]) if req.read_covariance else None
    metadata: dict[str, Any] = {
        "source": str(p),
        "storage": bag.storage,
        "topics": {role: {"name": conns[0].topic, "type": conns[0].msgtype} for role, conns in roles.items()},
        "rate_hz": req.rate_hz,
        "descriptor": desc_name,
        **({"descriptor_params": req.model.params} if req.model is not None else {}),
        "sampled_on": req.sample_role,
        "n_sampled": int(len(rows)),
        "n_dropped": int((~keep).sum()),
        "max_age_s": req.max_age_s,
        "gaps": gaps,
        "n_gap_frames": int(sum(g["frames"] for g in gaps.values())),
        "max_speed": req.max_speed,
        "max_yaw_rate": req.max_yaw_rate,
    }
    odom = _take(lookups["odom"], keep)
    odom_xyyaw = interpolate_poses(pose_series["odom"].xyyaw, odom)
    # the step between rows is measured over the time between the samples they got (a held message keeps its own)
    check_row_motion(p, req.topics["odom"], odom.used_ns, odom_xyyaw, req.max_speed, req.max_yaw_rate)
    if gt is not None and gt.datum is not None:  # the frame of a geodetic ground truth: what a pair must share
        lat, lon, alt = gt.datum
        source = "first fix" if datum is None else "given"
        metadata["gt_datum"] = {"lat_deg": lat, "lon_deg": lon, "alt_m": alt, "source": source}
    return Traverse(
        times_s=ns_to_seconds(rows[keep]),
        odom_xyyaw=odom_xyyaw,
        gt_xyyaw=None if gt is None else interpolate_poses(gt.xyyaw, _take(lookups["gt"], keep)),
        descriptors=descriptors,
        images=images,
        metadata=metadata,
        odom_covariance=None if odom_cov is None else _interpolate_covariance(odom_cov, odom),
    )


def _take(a: Association, keep: np.ndarray) -> Association:
    return Association(*(getattr(a, f)[keep] for f in ("before", "after", "weight", "used_ns", "ok", "leading", "gap")))


def _interpolate_covariance(cov: np.ndarray, a: Association) -> np.ndarray:
    """Covariances (K, 3, 3) at the rows: the convex combination of the neighbours' (positive semi-definite too)."""
    w = a.weight[:, None, None]
    out = cov[a.before].copy()
    mid = a.weight > 0
    out[mid] = (1.0 - w[mid]) * cov[a.before[mid]] + w[mid] * cov[a.after[mid]]
    return out


def _odometry_covariance(path: Path, topic: str, series: PoseSeries) -> np.ndarray | None:
    """The odometry's (x, y, yaw) pose covariance per message, checked; None where the type has none or all are 0."""
    cov = series.covariance
    if cov is None or not cov.any():
        return None
    bad = covariance_problem(cov)
    if bad is not None:
        raise DataError(
            f"{path}: topic {topic!r} message {int(bad[1][0])} field 'pose.covariance': its (x, y, yaw) block "
            f"{bad[0]}; expected a pose covariance (read_covariance=False leaves it out)"
        )
    return cov
