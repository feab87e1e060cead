"""Bag logs in and out: ROS1 ``.bag``, ROS2 sqlite3 and ROS2 mcap, read and written with rosbags.

Modules: :mod:`~.reader` (opening, storage detection), :mod:`~.stream` (the one pass over the messages every
reader makes) and :mod:`~.damage` (what the bag records it holds), :mod:`~.summary` (:func:`inspect`),
:mod:`~.sampling` (the authors' frame sampling), :mod:`~.convert` (one converter per ROS message type),
:mod:`~.poses` (pose series), :mod:`~.traverse_reader` (:func:`read_traverse`), :mod:`~.writer` (a writer for any
format), :mod:`~.builders` (messages to write) and :mod:`~.traverse_writer` (:func:`write_bag`).

Images come out as ``uint8``: mono images as ``(H, W)``, colour images as BGR ``(H, W, 3)`` (OpenCV order; alpha is
dropped; 16-bit images keep their high byte, i.e. the full 16-bit range scaled linearly to 8 bits).
"""

from __future__ import annotations

from vprfuse.datasets.bags.builders import MessageBuilder
from vprfuse.datasets.bags.convert import CONVERTERS, get_converter
from vprfuse.datasets.bags.convert.navsatfix import GNSS_MIN_STEP_M
from vprfuse.datasets.bags.damage import BagWarning, PartialRead, PartialReadWarning, UncheckedCountWarning
from vprfuse.datasets.bags.msgtypes import (
    COMPRESSED_IMAGE,
    DESCRIPTOR_TYPES,
    FLOAT32_ARRAY,
    FORMATS,
    GT_TYPES,
    IMAGE,
    IMAGE_FORMATS,
    IMAGE_TYPES,
    NAVSATFIX,
    ODOM_TYPES,
    ODOMETRY,
    PATH,
    POSE_COV_STAMPED,
    POSE_STAMPED,
)
from vprfuse.datasets.bags.poses import PoseSeries, read_poses
from vprfuse.datasets.bags.reader import BagMessage
from vprfuse.datasets.bags.sampling import SAMPLE_TOLERANCE, sample_indices
from vprfuse.datasets.bags.stamps import ns_to_seconds, seconds_to_ns
from vprfuse.datasets.bags.stream import iter_messages
from vprfuse.datasets.bags.summary import BagInfo, TopicInfo, inspect
from vprfuse.datasets.bags.traverse_reader import DESCRIPTOR_BATCH, read_traverse
from vprfuse.datasets.bags.traverse_writer import BagTopics, write_bag
from vprfuse.datasets.bags.writer import BagWriter, open_writer

__all__ = [
    "COMPRESSED_IMAGE",
    "CONVERTERS",
    "DESCRIPTOR_BATCH",
    "DESCRIPTOR_TYPES",
    "FLOAT32_ARRAY",
    "FORMATS",
    "GNSS_MIN_STEP_M",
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
    "SAMPLE_TOLERANCE",
    "BagInfo",
    "BagMessage",
    "BagTopics",
    "BagWarning",
    "BagWriter",
    "MessageBuilder",
    "PartialRead",
    "PartialReadWarning",
    "PoseSeries",
    "TopicInfo",
    "UncheckedCountWarning",
    "get_converter",
    "inspect",
    "iter_messages",
    "ns_to_seconds",
    "open_writer",
    "read_poses",
    "read_traverse",
    "sample_indices",
    "seconds_to_ns",
    "write_bag",
]
