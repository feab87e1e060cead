"""Names of the bag formats and of the ROS message types each stream of a traverse may carry."""

from __future__ import annotations

__all__ = [
    "COMPRESSED_IMAGE",
    "DESCRIPTOR_TYPES",
    "FLOAT32_ARRAY",
    "FORMATS",
    "GT_TYPES",
    "IMAGE",
    "IMAGE_FORMATS",
    "IMAGE_TYPES",
    "NAVSATFIX",
    "ODOMETRY",
    "ODOM_TYPES",
    "PATH",
    "POSE_COV_STAMPED",
    "POSE_STAMPED",
]

#: Storage formats: ROS1 ``.bag``, ROS2 sqlite3 and ROS2 mcap.
FORMATS = ("ros1", "ros2-sqlite", "ros2-mcap")
#: How :func:`~vprfuse.datasets.bags.write_bag` stores images.
IMAGE_FORMATS = ("raw", "compressed")

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
FLOAT32_ARRAY = "std_msgs/msg/Float32MultiArray"

#: Types each stream of a traverse accepts.
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
ODOM_TYPES = (ODOMETRY, POSE_COV_STAMPED, POSE_STAMPED)
GT_TYPES = (ODOMETRY, POSE_COV_STAMPED, POSE_STAMPED, NAVSATFIX)
DESCRIPTOR_TYPES = (FLOAT32_ARRAY,)
