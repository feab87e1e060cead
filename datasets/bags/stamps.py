"""Message stamps: integer nanoseconds, exact conversion to and from float seconds, and the order check."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from vprfuse.errors import DataError

__all__ = ["NS", "check_increasing", "header_stamp_ns", "ns_to_seconds", "seconds_to_ns"]

NS = 1_000_000_000


def seconds_to_ns(times_s: np.ndarray | Sequence[float]) -> np.ndarray:
    """Nearest integer nanoseconds of float seconds, exactly (no float64 rounding of ``t * 1e9``).

    Parameters
    ----------
    times_s : array_like, shape (N,)
        Seconds, finite and non-negative.

    Returns
    -------
    ndarray, shape (N,), int64
        ``round(t * 1e9)`` computed as whole seconds plus the rounded fraction, so that
        ``ns_to_seconds(seconds_to_ns(t)) == t`` bitwise for epoch-scale stamps.
    """
    t = np.asarray(times_s, dtype=np.float64)
    sec = np.floor(t)
    frac_ns = np.rint((t - sec) * 1e9)  # t - floor(t) is exact (Sterbenz) for t >= 1
    return sec.astype(np.int64) * NS + frac_ns.astype(np.int64)


def ns_to_seconds(stamps_ns: np.ndarray | Sequence[int]) -> np.ndarray:
    """Float64 seconds of integer nanoseconds (whole seconds plus fraction, so no 2**53 precision loss).

    Parameters
    ----------
    stamps_ns : array_like, shape (N,), int

    Returns
    -------
    ndarray, shape (N,), float64
    """
    ns = np.asarray(stamps_ns, dtype=np.int64)
    return (ns // NS).astype(np.float64) + (ns % NS).astype(np.float64) / 1e9


def header_stamp_ns(msg: Any, recv_ns: int) -> int:
    """A message's header stamp in ns; the receive time where the stamp is zero or there is no header."""
    header = getattr(msg, "header", None)
    if header is None:
        return int(recv_ns)
    ns = int(header.stamp.sec) * NS + int(header.stamp.nanosec)
    return ns if ns != 0 else int(recv_ns)


def check_increasing(stamps_ns: np.ndarray, path: Any, topic: str) -> None:
    """Raise naming the first message whose stamp does not follow its predecessor's."""
    if len(stamps_ns) > 1:
        d = np.diff(stamps_ns)
        if np.any(d <= 0):
            i = int(np.argmax(d <= 0)) + 1
            raise DataError(
                f"{path}: topic {topic!r} field 'header.stamp' must be strictly increasing; message {i} has "
                f"{int(stamps_ns[i])} ns after {int(stamps_ns[i - 1])} ns (unsorted or duplicate stamps)"
            )
