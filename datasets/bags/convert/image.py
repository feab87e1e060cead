"""``sensor_msgs/Image``: raw pixels by ``encoding`` to uint8 mono (H, W) or BGR (H, W, 3).

Colour comes out in OpenCV's BGR order (alpha dropped; ``8UC3`` is taken as BGR as cv_bridge does); 16-bit
images keep their high byte, i.e. the full 16-bit range scaled linearly to 8 bits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert.base import ImageConverter
from vprfuse.datasets.bags.msgtypes import IMAGE
from vprfuse.errors import DataError

__all__ = ["CONVERTER", "ENCODINGS", "read"]

#: encoding -> (channels, bytes per channel, channel order)
ENCODINGS: dict[str, tuple[int, int, str]] = {
    "mono8": (1, 1, "mono"),
    "8UC1": (1, 1, "mono"),
    "mono16": (1, 2, "mono"),
    "16UC1": (1, 2, "mono"),
    "bgr8": (3, 1, "bgr"),
    "8UC3": (3, 1, "bgr"),
    "rgb8": (3, 1, "rgb"),
    "bgra8": (4, 1, "bgra"),
    "8UC4": (4, 1, "bgra"),
    "rgba8": (4, 1, "rgba"),
    "bgr16": (3, 2, "bgr"),
    "16UC3": (3, 2, "bgr"),
    "rgb16": (3, 2, "rgb"),
    "bgra16": (4, 2, "bgra"),
    "rgba16": (4, 2, "rgba"),
}
# channel order -> index that turns it into BGR
_TO_BGR = {"bgr": [0, 1, 2], "rgb": [2, 1, 0], "bgra": [0, 1, 2], "rgba": [2, 1, 0]}


def read(msg: Any, where: str) -> np.ndarray:
    """The image of one message as uint8 mono (H, W) or BGR (H, W, 3); ``where`` prefixes error messages."""
    enc = str(msg.encoding)
    if enc not in ENCODINGS:
        raise DataError(f"{where} field 'encoding' is {enc!r}; expected one of {', '.join(ENCODINGS)}")
    ch, nbytes, order = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = w * ch * nbytes
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < row_bytes or data.size < h * step:
        raise DataError(
            f"{where}: undecodable image; expected height*step = {h}*{step} >= {h * row_bytes} bytes with "
            f"step >= width*{ch * nbytes} = {row_bytes}, got {data.size} bytes"
        )
    rows = data[: h * step].reshape(h, step)[:, :row_bytes]
    if nbytes == 2:
        px = np.ascontiguousarray(rows).view(">u2" if msg.is_bigendian else "<u2")
        px = (px >> 8).astype(np.uint8)
    else:
        px = rows
    px = px.reshape(h, w, ch)
    img = px[:, :, 0] if order == "mono" else px[:, :, _TO_BGR[order]]
    return np.ascontiguousarray(img)


CONVERTER = ImageConverter(IMAGE, read)
