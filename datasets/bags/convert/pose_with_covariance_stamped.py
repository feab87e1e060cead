"""``geometry_msgs/PoseWithCovarianceStamped`` (AMCL's pose): ``pose.pose`` and ``pose.covariance``."""

from __future__ import annotations

from vprfuse.datasets.bags.convert.base import PoseConverter, planar_from_quaternion, read_pose_with_covariance
from vprfuse.datasets.bags.msgtypes import POSE_COV_STAMPED

CONVERTER = PoseConverter(POSE_COV_STAMPED, read_pose_with_covariance, planar_from_quaternion, has_covariance=True)
