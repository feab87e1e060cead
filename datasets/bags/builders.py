"""ROS messages built for writing: headers, poses, odometry, paths, images and descriptors, for ROS1 or ROS2.

One :class:`MessageBuilder` holds the format's typestore, so the same call gives a ROS1 message (headers with
``seq``) or a ROS2 one. The builders cover the types vprfuse writes; other types are built from
``builder.types[msgtype](...)`` directly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from vprfuse.datasets.bags.convert.base import PLANAR_COVARIANCE_INDEX
from vprfuse.datasets.bags.msgtypes import (
    COMPRESSED_IMAGE,
    FLOAT32_ARRAY,
    IMAGE,
    NAVSATFIX,
    ODOMETRY,
    PATH,
    POSE_STAMPED,
)
from vprfuse.datasets.bags.reader import typestore
from vprfuse.datasets.bags.stamps import NS
from vprfuse.errors import DataError

__all__ = ["MessageBuilder", "planar_covariance_36"]


def planar_covariance_36(cov3: np.ndarray | None) -> np.ndarray:
    """A row-major 6x6 pose covariance (36,) holding a planar (x, y, yaw) covariance (3, 3); zeros for None."""
    out = np.zeros((6, 6), dtype=np.float64)
    if cov3 is not None:
        idx = list(PLANAR_COVARIANCE_INDEX)
        out[np.ix_(idx, idx)] = np.asarray(cov3, dtype=np.float64).reshape(3, 3)
    return out.reshape(36)


class MessageBuilder:
    """Builds messages with one typestore (ROS1 Noetic or ROS2 Humble) and serialises them for that format."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.typestore = typestore(ros1)
        self.types = self.typestore.types

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        """Bytes of ``msg`` as the format stores them (ROS1 serialisation or CDR)."""
        ts = self.typestore
        return ts.serialize_ros1(msg, msgtype) if self.ros1 else ts.serialize_cdr(msg, msgtype)

    def header(self, seq: int, stamp_ns: int, frame: str) -> Any:
        """``std_msgs/Header`` stamped ``stamp_ns`` (``seq`` is kept for ROS1 only)."""
        stamp = self.types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // NS), nanosec=int(stamp_ns % NS))
        kw: dict[str, Any] = {"stamp": stamp, "frame_id": frame}
        if self.ros1:
            kw["seq"] = seq
        return self.types["std_msgs/msg/Header"](**kw)

    def pose(self, xyyaw: Sequence[float]) -> Any:
        """``geometry_msgs/Pose`` of a planar pose (x m, y m, yaw rad) at z = 0."""
        t = self.types
        x, y, yaw = (float(v) for v in xyyaw)
        return t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )

    def odometry(
        self,
        seq: int,
        stamp_ns: int,
        frame: str,
        xyyaw: Sequence[float],
        covariance: np.ndarray | None = None,
        child_frame: str = "base_link",
    ) -> Any:
        """``nav_msgs/Odometry`` of a planar pose; ``covariance`` (3, 3) fills the (x, y, yaw) block, twist zero."""
        t = self.types
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return t[ODOMETRY](
            header=self.header(seq, stamp_ns, frame),
            child_frame_id=child_frame,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(xyyaw), covariance=planar_covariance_36(covariance)
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
            ),
        )

    def pose_stamped(self, seq: int, stamp_ns: int, frame: str, xyyaw: Sequence[float]) -> Any:
        """``geometry_msgs/PoseStamped`` of a planar pose."""
        return self.types[POSE_STAMPED](header=self.header(seq, stamp_ns, frame), pose=self.pose(xyyaw))

    def path(self, seq: int, stamp_ns: int, frame: str, stamps_ns: Sequence[int], xyyaw: np.ndarray) -> Any:
        """``nav_msgs/Path`` of planar poses (N, 3), each a PoseStamped at its own stamp."""
        poses = [self.pose_stamped(i, int(s), frame, p) for i, (s, p) in enumerate(zip(stamps_ns, xyyaw, strict=True))]
        return self.types[PATH](header=self.header(seq, stamp_ns, frame), poses=poses)

    def image(self, seq: int, stamp_ns: int, img: np.ndarray, frame: str = "camera") -> Any:
        """``sensor_msgs/Image``: ``mono8`` for (H, W), ``bgr8`` for (H, W, 3) uint8."""
        h, w = img.shape[:2]
        ch = 1 if img.ndim == 2 else 3
        return self.types[IMAGE](
            header=self.header(seq, stamp_ns, frame),
            height=h,
            width=w,
            encoding="mono8" if ch == 1 else "bgr8",
            is_bigendian=0,
            step=w * ch,
            data=np.ascontiguousarray(img, dtype=np.uint8).reshape(-1),
        )

    def compressed_image(self, seq: int, stamp_ns: int, img: np.ndarray, frame: str = "camera") -> Any:
        """``sensor_msgs/CompressedImage`` holding a lossless PNG of a mono or BGR uint8 image."""
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 mono/BGR image
            raise DataError(f"image {seq}: OpenCV could not PNG-encode an image of shape {img.shape}")
        fmt = "mono8; png compressed" if img.ndim == 2 else "bgr8; png compressed bgr8"
        return self.types[COMPRESSED_IMAGE](
            header=self.header(seq, stamp_ns, frame), format=fmt, data=buf.reshape(-1).astype(np.uint8)
        )

    def navsat_fix(self, seq: int, stamp_ns: int, frame: str, lat_deg: float, lon_deg: float, alt_m: float) -> Any:
        """``sensor_msgs/NavSatFix`` of one GNSS fix (status FIX, GPS service, covariance unknown)."""
        t = self.types
        return t[NAVSATFIX](
            header=self.header(seq, stamp_ns, frame),
            status=t["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
            latitude=float(lat_deg),
            longitude=float(lon_deg),
            altitude=float(alt_m),
            position_covariance=np.zeros(9),
            position_covariance_type=0,
        )

    def float32_array(self, vec: np.ndarray, label: str) -> Any:
        """``std_msgs/Float32MultiArray`` of one vector, its one dimension labelled ``label``."""
        t = self.types
        d = int(vec.shape[0])
        layout = t["std_msgs/msg/MultiArrayLayout"](
            dim=[t["std_msgs/msg/MultiArrayDimension"](label=label, size=d, stride=d)], data_offset=0
        )
        return t[FLOAT32_ARRAY](layout=layout, data=np.ascontiguousarray(vec, dtype=np.float32))
