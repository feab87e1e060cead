"""The authors' frame sampling (``ros_tools.rip_bag``, docs/paper.md §10) on integer-nanosecond stamps.

A row is taken when its stamp is more than ``(1 - SAMPLE_TOLERANCE) / rate_hz`` seconds after the last taken one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vprfuse.datasets.bags.stamps import NS, check_increasing
from vprfuse.errors import ConfigError

__all__ = ["SAMPLE_TOLERANCE", "Sampler", "check_rate", "sample_indices"]

#: Sampling tolerance as a fraction of the period: at 10 Hz an image is taken when it is more than 90 ms after the
#: last emitted row. This keeps every frame of a camera at the sampling rate despite float noise and a few ms of
#: stamp jitter (the authors' strict "> 0.1 s" keeps about every other one), and still takes every second frame at
#: 20 Hz and every third at 30 Hz; the price is that a source between 10 and 11.1 Hz passes through unthinned.
SAMPLE_TOLERANCE = 0.1


class Sampler:
    """Online form of the sampling over strictly increasing stamps (integer ns); ``None`` keeps every stamp."""

    def __init__(self, rate_hz: float | None) -> None:
        if rate_hz is None:
            self.threshold_ns: int | None = None
        else:
            period_ns = round(NS / rate_hz)
            self.threshold_ns = period_ns - round(SAMPLE_TOLERANCE * period_ns)
        self.last_ns: int | None = None

    def accept(self, stamp_ns: int) -> bool:
        """Whether the row at ``stamp_ns`` is taken (and, if so, remember it)."""
        if self.threshold_ns is not None and self.last_ns is not None and stamp_ns - self.last_ns <= self.threshold_ns:
            return False
        self.last_ns = stamp_ns
        return True


def check_rate(rate_hz: float | None) -> float | None:
    """``rate_hz`` as a positive finite float, or None; anything else is an error naming the argument."""
    if rate_hz is None:
        return None
    try:
        r = float(rate_hz)
    except (TypeError, ValueError):
        raise ConfigError(f"argument 'rate_hz': expected a positive number of Hz or None, got {rate_hz!r}") from None
    if not math.isfinite(r) or r <= 0:
        raise ConfigError(f"argument 'rate_hz': expected a positive number of Hz or None, got {rate_hz!r}")
    return r


def sample_indices(stamps_ns: np.ndarray | Sequence[int], rate_hz: float | None = 10.0) -> np.ndarray:
    """Rows the authors' sampling keeps from strictly increasing stamps.

    A stamp is kept when it is more than ``(1 - SAMPLE_TOLERANCE) / rate_hz`` seconds after the last kept one
    (the first is always kept); ``rate_hz=None`` keeps every stamp.

    Parameters
    ----------
    stamps_ns : array_like, shape (N,), int
        Integer nanoseconds, strictly increasing.
    rate_hz : float or None
        Sampling rate, Hz.

    Returns
    -------
    ndarray, shape (M,), int64
        Indices into ``stamps_ns``.
    """
    s = np.asarray(stamps_ns, dtype=np.int64)
    check_increasing(s, "<array>", "stamps_ns")
    sampler = Sampler(check_rate(rate_hz))
    return np.array([i for i, t in enumerate(s.tolist()) if sampler.accept(t)], dtype=np.int64)
