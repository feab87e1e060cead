"""``std_msgs/Float32MultiArray``: a precomputed descriptor; ``layout.dim[0].label`` names the descriptor."""

from __future__ import annotations

from typing import Any

import numpy as np

from vprfuse.datasets.bags.convert.base import ArrayConverter
from vprfuse.datasets.bags.msgtypes import FLOAT32_ARRAY


def read(msg: Any) -> tuple[np.ndarray, str]:
    """The float32 vector and the label of its first dimension ("" when the layout has none)."""
    dims = list(msg.layout.dim)
    return np.array(msg.data, dtype=np.float32), str(dims[0].label) if dims else ""


CONVERTER = ArrayConverter(FLOAT32_ARRAY, read)
