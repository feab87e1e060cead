"""``nav_msgs/Odometry``: the pose (``pose.pose``) and its covariance (``pose.covariance``); the twist is unused."""

from __future__ import annotations

from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert.base import PoseConverter, PoseReading, planar_from_quaternion, pose_values
from vprfuse.datasets.bags.msgtypes import ODOMETRY


def read(msg: Any) -> PoseReading:
    """Position, orientation and pose covariance of one Odometry message."""
    return PoseReading(pose_values(msg.pose.pose), np.asarray(msg.pose.covariance, dtype=np.float64))


CONVERTER = PoseConverter(ODOMETRY, read, planar_from_quaternion, has_covariance=True)
