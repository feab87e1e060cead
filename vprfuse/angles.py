"""Angle wrapping, defined once for every layer (data sets, the integrity monitor and the localizers).

It lives at the package root, below :mod:`vprfuse.datasets`, because data only flows one way
(``datasets`` → ``integrity`` → ``fusion``): the synthetic worlds need it and may not import the fusion core.
:func:`vprfuse.fusion.core.se2.wrap_angle` is this same function.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np

__all__ = ["wrap_angle"]

_TWO_PI = 2.0 * math.pi


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...
def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angles (rad) wrapped into [-pi, pi); a float in gives a float out.

    Parameters
    ----------
    a : float or array_like
        Angles, rad, any shape.

    Returns
    -------
    float or ndarray
        ``(a + pi) mod 2 pi - pi``: a Python float for a scalar, else a float64 array of ``a``'s shape.
    """
    if isinstance(a, float) or np.ndim(a) == 0:  # a float first: the filters' per-frame loops pass scalars
        return (float(a) + math.pi) % _TWO_PI - math.pi
    return (np.asarray(a, dtype=np.float64) + math.pi) % _TWO_PI - math.pi
