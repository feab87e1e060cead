"""What a message converter is: one ROS message type read into numbers a traverse holds."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ArrayConverter", "ImageConverter", "PoseConverter", "PoseReading", "planar_from_quaternion"]

#: Rows/columns of a ROS 6x6 pose covariance (x, y, z, roll, pitch, yaw) that a planar pose keeps.
PLANAR_COVARIANCE_INDEX = (0, 1, 5)


@dataclass(frozen=True)
class PoseReading:
    """One message's pose before the series is finished.

    Attributes
    ----------
    values : tuple of float
        The type's raw numbers: position and quaternion ``(x, y, qx, qy, qz, qw)`` or a fix ``(lat, lon, alt)``.
    covariance : ndarray, shape (36,), or None
        The message's 6x6 pose covariance, row-major, where the type has one.
    """

    values: tuple[float, ...]
    covariance: np.ndarray | None = None


@dataclass(frozen=True)
class PoseConverter:
    """A pose type: ``read`` takes one message (None where it carries no pose), ``to_xyyaw`` finishes a series.

    ``to_xyyaw`` maps the stacked ``values`` of a topic, shape (N, k), to planar poses (x m, y m, yaw rad), shape
    (N, 3); it sees the whole series because a fix becomes metres about a datum and a heading of travel. A geodetic
    type has ``datum_of`` (the series' default datum, ``(lat deg, lon deg, alt m)``) and its ``to_xyyaw`` takes a
    ``datum`` as second argument.
    """

    msgtype: str
    read: Callable[[Any], PoseReading | None]
    to_xyyaw: Callable[..., np.ndarray]
    has_covariance: bool
    datum_of: Callable[[np.ndarray], tuple[float, float, float] | None] | None = None

    @property
    def geodetic(self) -> bool:
        """True where the type's positions are geodetic and become metres about a datum."""
        return self.datum_of is not None


@dataclass(frozen=True)
class ImageConverter:
    """An image type: ``read(msg, where)`` gives uint8 mono (H, W) or BGR (H, W, 3); ``where`` prefixes errors."""

    msgtype: str
    read: Callable[[Any, str], np.ndarray]


@dataclass(frozen=True)
class ArrayConverter:
    """A descriptor type: ``read(msg)`` gives a float32 vector and the label its writer stored."""

    msgtype: str
    read: Callable[[Any], tuple[np.ndarray, str]]


def planar_from_quaternion(values: np.ndarray) -> np.ndarray:
    """Planar poses of stacked ``(x, y, qx, qy, qz, qw)`` rows: x, y and the yaw (about z, ZYX convention).

    Parameters
    ----------
    values : ndarray, shape (N, 6)

    Returns
    -------
    ndarray, shape (N, 3)
    """
    a = np.asarray(values, dtype=np.float64).reshape(-1, 6)
    qx, qy, qz, qw = a[:, 2], a[:, 3], a[:, 4], a[:, 5]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return np.column_stack([a[:, 0], a[:, 1], yaw])


def pose_values(pose: Any) -> tuple[float, ...]:
    """``(x, y, qx, qy, qz, qw)`` of a ``geometry_msgs/Pose``."""
    p, q = pose.position, pose.orientation
    return (float(p.x), float(p.y), float(q.x), float(q.y), float(q.z), float(q.w))


def read_pose_with_covariance(msg: Any) -> PoseReading:
    """Position, orientation and pose covariance of a message holding ``pose.pose`` and ``pose.covariance``
    (``nav_msgs/Odometry``, ``geometry_msgs/PoseWithCovarianceStamped``)."""
    return PoseReading(pose_values(msg.pose.pose), np.asarray(msg.pose.covariance, dtype=np.float64))


def planar_covariance(cov36: np.ndarray) -> np.ndarray:
    """The (x, y, yaw) block of stacked row-major 6x6 covariances, shape (N, 3, 3) (m², m·rad, rad²)."""
    c = np.asarray(cov36, dtype=np.float64).reshape(-1, 6, 6)
    keep = list(PLANAR_COVARIANCE_INDEX)
    return c[:, keep][:, :, keep]
