"""``geometry_msgs/PoseStamped``: ``pose`` only (the type has no covariance)."""

from __future__ import annotations

from typing import Any

from vprfuse.datasets.bags.convert.base import PoseConverter, PoseReading, planar_from_quaternion, pose_values
from vprfuse.datasets.bags.msgtypes import POSE_STAMPED


def read(msg: Any) -> PoseReading:
    """Position and orientation of one message."""
    return PoseReading(pose_values(msg.pose))


CONVERTER = PoseConverter(POSE_STAMPED, read, planar_from_quaternion, has_covariance=False)
