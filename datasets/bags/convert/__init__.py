"""One small converter per ROS message type, behind one registry ``msgtype -> converter``.

Adding a message type is one module here (a ``read`` function and a ``CONVERTER``) plus its entry below; the
readers look converters up by the topic's type.
"""

from __future__ import annotations

from vprfuse.datasets.bags.convert import (
    compressed_image,
    float32_multiarray,
    image,
    navsatfix,
    odometry,
    pose_stamped,
    pose_with_covariance_stamped,
)
from vprfuse.datasets.bags.convert.base import (
    ArrayConverter,
    ImageConverter,
    PoseConverter,
    PoseReading,
    planar_covariance,
)

__all__ = [
    "CONVERTERS",
    "ArrayConverter",
    "ImageConverter",
    "PoseConverter",
    "PoseReading",
    "get_converter",
    "planar_covariance",
]

Converter = PoseConverter | ImageConverter | ArrayConverter

#: ROS2-style message type name -> its converter.
CONVERTERS: dict[str, Converter] = {
    c.msgtype: c
    for c in (
        image.CONVERTER,
        compressed_image.CONVERTER,
        odometry.CONVERTER,
        pose_with_covariance_stamped.CONVERTER,
        pose_stamped.CONVERTER,
        navsatfix.CONVERTER,
        float32_multiarray.CONVERTER,
    )
}


def get_converter(msgtype: str) -> Converter:
    """The converter of ``msgtype``; ``KeyError`` for a type without one (the readers check types first)."""
    return CONVERTERS[msgtype]
