"""A :class:`~vprfuse.datasets.traverse.Traverse` written as a real bag log that ``read_traverse`` reads back."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from vprfuse.datasets.bags.builders import MessageBuilder
from vprfuse.datasets.bags.convert.navsatfix import local_enu_to_geodetic
from vprfuse.datasets.bags.msgtypes import COMPRESSED_IMAGE, FLOAT32_ARRAY, IMAGE, IMAGE_FORMATS, NAVSATFIX, ODOMETRY
from vprfuse.datasets.bags.stamps import seconds_to_ns
from vprfuse.datasets.bags.writer import check_bag_path, open_writer
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError, DataError

__all__ = ["BagTopics", "write_bag"]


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
        Ground truth (``nav_msgs/Odometry``, frame ``map``; ``sensor_msgs/NavSatFix`` where :func:`write_bag` is
        given a ``gt_datum``).
    descriptor : str or None
        Precomputed descriptors (``std_msgs/Float32MultiArray``); left out by default.
    """

    image: str | None = "/camera/image_raw"
    odom: str = "/odom"
    gt: str | None = "/ground_truth/odom"
    descriptor: str | None = None


@dataclass(frozen=True)
class _Stream:
    role: str
    topic: str
    msgtype: str


def _check(traverse: Traverse, image_format: str, topics: BagTopics) -> None:
    if not isinstance(traverse, Traverse):
        raise TypeError(f"argument 'traverse': expected a Traverse, got {type(traverse).__name__}")
    traverse.validate()
    if image_format not in IMAGE_FORMATS:
        raise ConfigError(f"argument 'image_format': expected one of {', '.join(IMAGE_FORMATS)}, got {image_format!r}")
    if not isinstance(topics, BagTopics):
        raise TypeError(f"argument 'topics': expected a BagTopics, got {type(topics).__name__}")
    if not isinstance(topics.odom, str) or not topics.odom:
        raise ConfigError("argument 'topics': field 'odom' must be a topic name; odometry is always written")


def _streams(traverse: Traverse, topics: BagTopics, image_format: str, geodetic: bool) -> list[_Stream]:
    """The streams to write: those with a topic that the traverse has, checked to have distinct topics."""
    t_s = traverse.times_s
    if len(t_s) and (t_s[0] < 0 or t_s[-1] >= 2**31):
        raise DataError(f"{traverse.source}: field 'times_s' must lie in [0, 2**31) s for ROS stamps")
    streams: list[_Stream] = []
    if topics.image is not None and traverse.images is not None:
        im = traverse.images
        if not (im.ndim == 3 or (im.ndim == 4 and im.shape[3] == 3)):
            raise DataError(f"{traverse.source}: field 'images' must be mono (N,H,W) or BGR (N,H,W,3), got {im.shape}")
        streams.append(_Stream("image", topics.image, COMPRESSED_IMAGE if image_format == "compressed" else IMAGE))
    streams.append(_Stream("odom", topics.odom, ODOMETRY))
    if topics.gt is not None and traverse.gt_xyyaw is not None:
        streams.append(_Stream("gt", topics.gt, NAVSATFIX if geodetic else ODOMETRY))
    if topics.descriptor is not None and traverse.descriptors is not None:
        streams.append(_Stream("descriptor", topics.descriptor, FLOAT32_ARRAY))
    names = [s.topic for s in streams]
    if len(set(names)) != len(names):
        raise ConfigError(f"argument 'topics': streams must have distinct topics, got {names}")
    return streams


def _message(
    build: MessageBuilder, stream: _Stream, traverse: Traverse, i: int, ns: int, fixes: np.ndarray | None
) -> Any:
    """Row ``i`` of one stream as a message stamped ``ns`` (``fixes``: the ground truth as (lat, lon, alt), (N, 3))."""
    if stream.role == "image":
        img = traverse.images[i]  # type: ignore[index]
        return build.compressed_image(i, ns, img) if stream.msgtype == COMPRESSED_IMAGE else build.image(i, ns, img)
    if stream.role == "odom":
        cov = None if traverse.odom_covariance is None else traverse.odom_covariance[i]
        return build.odometry(i, ns, "odom", traverse.odom_xyyaw[i], cov)
    if stream.role == "gt" and fixes is not None:
        return build.navsat_fix(i, ns, "gps", *fixes[i])
    if stream.role == "gt":
        return build.odometry(i, ns, "map", traverse.gt_xyyaw[i])  # type: ignore[index]
    return build.float32_array(traverse.descriptors[i], str(traverse.metadata.get("descriptor") or ""))  # type: ignore[index]


def write_bag(
    traverse: Traverse,
    path: str | os.PathLike[str],
    format: Literal["ros1", "ros2-sqlite", "ros2-mcap"] = "ros1",
    topics: BagTopics = BagTopics(),  # noqa: B008 - frozen dataclass, immutable default
    image_format: Literal["raw", "compressed"] = "raw",
    overwrite: bool = False,
    progress: bool = False,
    gt_datum: tuple[float, float, float] | None = None,
) -> Path:
    """Write a traverse as a real bag log that ``read_traverse`` reads back unchanged.

    One message per row on each stream, all stamped (header and receive time) with ``times_s`` in integer
    nanoseconds (``seconds_to_ns``): images as ``sensor_msgs/Image`` ``mono8``/``bgr8`` or, with
    ``image_format="compressed"``, ``sensor_msgs/CompressedImage`` PNG (lossless); odometry and ground truth as
    ``nav_msgs/Odometry`` (frames ``odom`` and ``map``, child ``base_link``, zero twist; the odometry carries
    ``odom_covariance`` in its (x, y, yaw) pose covariance where the traverse has one, else zeros);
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
        Replace an existing ``path``; otherwise an existing path is an error.
    progress : bool
        Show a tqdm bar over rows.
    gt_datum : (lat deg, lon deg, alt m), optional
        Write the ground truth as GNSS fixes instead: ``sensor_msgs/NavSatFix`` (frame ``gps``), its x/y taken as
        east/north metres about this datum at the datum's height (its yaw is not written; a reader takes the
        heading of travel).

    Returns
    -------
    Path
        ``path``. The bag is written under a temporary sibling and renamed into place at the end, so an
        interrupted write leaves nothing at ``path``.
    """
    _check(traverse, image_format, topics)
    check_bag_path(path, format, overwrite)
    streams = _streams(traverse, topics, image_format, gt_datum is not None)
    fixes = None
    if gt_datum is not None and traverse.gt_xyyaw is not None:
        gt = traverse.gt_xyyaw
        fixes = local_enu_to_geodetic(gt[:, 0], gt[:, 1], tuple(float(v) for v in gt_datum))  # type: ignore[arg-type]
    stamps = seconds_to_ns(traverse.times_s).tolist()
    p = Path(path)
    with open_writer(p, format, overwrite=overwrite) as w:
        conns = [(s, w.add_topic(s.topic, s.msgtype)) for s in streams]
        for i in tqdm(range(len(stamps)), disable=not progress, desc=f"writing {p.name}", unit="row"):
            for s, conn in conns:
                w.write(conn, stamps[i], _message(w.build, s, traverse, i, stamps[i], fixes))
    return p
