"""The authors' frame sampling (``ros_tools.rip_bag``, docs/paper.md §10) on integer-nanosecond stamps, and the
time-aware association of every other stream with the sampled rows.

A row is taken when its stamp is more than ``(1 - SAMPLE_TOLERANCE) / rate_hz`` seconds after the last taken one.

A row's pose on another topic (odometry, ground truth) comes only from messages close to the row's stamp
(:func:`associate`): interpolated between the neighbours before and after it where both lie within ``max_age``,
else the nearer neighbour where it does; a row with neither is in a *gap* of that topic. Holding the latest
message however old would give every frame of a silent stretch the same stale pose, and score the frames after
the end of a ground truth against its last pose.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vprfuse.datasets.bags.stamps import NS, check_increasing
from vprfuse.errors import ConfigError

__all__ = [
    "MAX_AGE_S",
    "SAMPLE_TOLERANCE",
    "Association",
    "Sampler",
    "associate",
    "check_max_age",
    "check_rate",
    "interpolate_poses",
    "sample_indices",
]

#: Sampling tolerance as a fraction of the period: at 10 Hz an image is taken when it is more than 90 ms after the
#: last emitted row. This keeps every frame of a camera at the sampling rate despite float noise and a few ms of
#: stamp jitter (the authors' strict "> 0.1 s" keeps about every other one), and still takes every second frame at
#: 20 Hz and every third at 30 Hz; the price is that a source between 10 and 11.1 Hz passes through unthinned.
SAMPLE_TOLERANCE = 0.1
#: Default age limit, s: a row's odometry and ground truth come from messages at most this far from its stamp. It
#: passes a pose topic at 1.5 Hz (AMCL; the nearest message is then at most 0.33 s away) and stops a stall of the
#: topic from filling frames with one stale pose.
MAX_AGE_S = 0.5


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


def check_max_age(max_age_s: float) -> float:
    """``max_age_s`` as a positive float (``inf``: any age); anything else is an error naming the argument."""
    try:
        v = float(max_age_s)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(max_age_s, bool) or not v > 0:  # rejects NaN too
        raise ConfigError(
            f"argument 'max_age': expected a positive number of seconds (inf: any age), got {max_age_s!r}"
        )
    return v


@dataclass(frozen=True)
class Association:
    """Where each row's value of one stream comes from (:func:`associate`).

    Attributes
    ----------
    before, after : ndarray, shape (M,), int64
        Message indices interpolated between (equal where one message is taken as it is); valid where ``ok``.
    weight : ndarray, shape (M,), float64
        Share of ``after`` in the interpolation, in [0, 1] (0 where ``before`` is taken as it is).
    used_ns : ndarray, shape (M,), int64
        Stamp of the sample the row gets: the row's own stamp where interpolated, the message's where held.
    ok : ndarray, shape (M,), bool
        The row has a value.
    leading : ndarray, shape (M,), bool
        The row precedes the stream's first message (dropped, as a log's topics start at different times).
    gap : ndarray, shape (M,), bool
        The row lies after the first message but no message is within ``max_age`` of it.
    """

    before: np.ndarray
    after: np.ndarray
    weight: np.ndarray
    used_ns: np.ndarray
    ok: np.ndarray
    leading: np.ndarray
    gap: np.ndarray


def associate(rows_ns: np.ndarray, stamps_ns: np.ndarray, max_age_ns: float) -> Association:
    """Associate strictly increasing message stamps with row stamps, no message older or newer than ``max_age_ns``.

    A message at the row's stamp is taken as it is; else the neighbours before and after are interpolated where
    both are within ``max_age_ns``, else the nearer one is taken where it is within ``max_age_ns``.

    Parameters
    ----------
    rows_ns : ndarray, shape (M,), int64
        Row stamps, ns.
    stamps_ns : ndarray, shape (K,), int64
        Message stamps, ns, strictly increasing.
    max_age_ns : float
        Age limit, ns (``inf``: any age, so that only rows before the first message lack a value).
    """
    rows = np.asarray(rows_ns, dtype=np.int64)
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    m, k = rows.size, stamps.size
    if k == 0:
        none = np.zeros(m, dtype=np.int64)
        return Association(none, none, np.zeros(m), rows.copy(), np.zeros(m, bool), np.ones(m, bool), np.zeros(m, bool))
    b = np.searchsorted(stamps, rows, side="right") - 1
    a = np.searchsorted(stamps, rows, side="left")
    has_b, has_a = b >= 0, a < k
    bc, ac = np.clip(b, 0, k - 1), np.clip(a, 0, k - 1)
    age_b = np.where(has_b, (rows - stamps[bc]).astype(np.float64), np.inf)
    age_a = np.where(has_a, (stamps[ac] - rows).astype(np.float64), np.inf)
    exact = age_b == 0
    interp = ~exact & (age_b <= max_age_ns) & (age_a <= max_age_ns)
    hold_b = ~exact & ~interp & (age_b <= age_a) & (age_b <= max_age_ns)
    hold_a = ~exact & ~interp & ~hold_b & (age_a <= max_age_ns)
    leading = ~has_b
    ok = (exact | interp | hold_b | hold_a) & ~leading
    before = np.where(hold_a, ac, bc)
    after = np.where(interp, ac, before)
    weight = np.zeros(m, dtype=np.float64)
    weight[interp] = age_b[interp] / (age_b[interp] + age_a[interp])
    used = rows.copy()
    used[hold_b | hold_a] = stamps[before[hold_b | hold_a]]
    return Association(before, after, weight, used, ok, leading, ~ok & ~leading)


def interpolate_poses(xyyaw: np.ndarray, assoc: Association) -> np.ndarray:
    """Planar poses (K, 3) at the rows of ``assoc``, shape (M, 3): x, y linear, yaw along the shorter arc.

    A row taken from one message gets that message's pose bitwise.
    """
    pb, pa = xyyaw[assoc.before], xyyaw[assoc.after]
    w = assoc.weight
    out = pb.copy()
    mid = w > 0
    if mid.any():
        d = pa[mid] - pb[mid]
        d[:, 2] = np.angle(np.exp(1j * d[:, 2]))
        out[mid] = pb[mid] + w[mid, None] * d
        out[mid, 2] = np.angle(np.exp(1j * out[mid, 2]))
    return out
