"""``sensor_msgs/CompressedImage``: any format OpenCV decodes (JPEG, PNG) to uint8 mono (H, W) or BGR (H, W, 3).

16-bit PNGs keep their high byte; alpha is dropped.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from vprfuse.datasets.bags.convert.base import ImageConverter
from vprfuse.datasets.bags.msgtypes import COMPRESSED_IMAGE
from vprfuse.errors import DataError


def read(msg: Any, where: str) -> np.ndarray:
    """The decoded image of one message; ``where`` prefixes error messages."""
    buf = np.asarray(msg.data, dtype=np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    except cv2.error:
        img = None
    if img is None:
        raise DataError(f"{where} field 'data': undecodable compressed image (format {msg.format!r})")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.dtype == np.uint16:
        img = np.right_shift(img, 8).astype(np.uint8)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise DataError(f"{where} field 'data': expected an 8/16-bit mono or colour image, got {img.dtype} {img.shape}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]  # BGRA -> BGR
    return np.ascontiguousarray(img)


CONVERTER = ImageConverter(COMPRESSED_IMAGE, read)
