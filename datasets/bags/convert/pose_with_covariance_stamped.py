"""``geometry_msgs/PoseWithCovarianceStamped`` (AMCL's pose): ``pose.pose`` and ``pose.covariance``."""

from __future__ import annotations

from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert.base import PoseConverter, PoseReading, planar_from_quaternion, pose_values
from vprfuse.datasets.bags.msgtypes import POSE_COV_STAMPED


def read(msg: Any) -> PoseReading:
    """Position, orientation and pose covariance of one message."""
    return PoseReading(pose_values(msg.pose.pose), np.asarray(msg.pose.covariance, dtype=np.float64))


CONVERTER = PoseConverter(POSE_COV_STAMPED, read, planar_from_quaternion, has_covariance=True)
