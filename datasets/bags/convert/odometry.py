"""``nav_msgs/Odometry``: the pose (``pose.pose``) and its covariance (``pose.covariance``); the twist is unused."""

from __future__ import annotations

from vprfuse.datasets.bags.convert.base import PoseConverter, planar_from_quaternion, read_pose_with_covariance
from vprfuse.datasets.bags.msgtypes import ODOMETRY

CONVERTER = PoseConverter(ODOMETRY, read_pose_with_covariance, planar_from_quaternion, has_covariance=True)
