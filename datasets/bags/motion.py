"""Implausible odometry is caught: a step faster than a maximum speed or yaw rate is an error, not a pose.

Wheel odometry moves smoothly; a step of a kilometre in one message is a glitch or a reset of the odometry frame
(a driver restart, a ``reset_odom`` service, a visual odometry that relocalized), and fed to a localizer it puts
the estimate that far off. The check runs on every message of the odometry topic, before rows are sampled:

* speed: the planar distance from the latest earlier message at least :data:`MIN_STEP_S` before it over the time
  between their stamps;
* yaw rate: the wrapped yaw change over the same span.

Measuring over at least :data:`MIN_STEP_S` keeps the stamp jitter of a fast topic from making a normal step look
fast, while the speed is still the robot's (at 50 Hz, each message is compared with the one three messages back); a
real jump still shows (1 km in one message is 20 km/s). Within the topic's first :data:`MIN_STEP_S` the span is
taken as :data:`MIN_STEP_S`.

A reset of the odometry frame is exactly such a jump and is refused the same way: the message names the
message and its stamp, so the log can be split there and each part used as its own traverse. It is not joined
automatically because the motion during the reset is unknown: bridging it with zero (or constant-velocity) motion
would hand the localizers a made-up step with a confident noise model. Where the robot really moves faster (a car,
a drone, a hand-held camera), raise the limit.

The same limits hold between consecutive rows of a traverse (:func:`check_row_motion`), over the time between the
samples the rows actually got, wherever odometry enters: at extraction, and for a traverse read from a file
(:func:`check_traverse_motion`, with the limits its extraction recorded), as a pipeline outside vprfuse may write one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vprfuse.angles import wrap_angle
from vprfuse.datasets.bags.poses import PoseSeries
from vprfuse.datasets.bags.stamps import NS
from vprfuse.errors import ConfigError, DataError

__all__ = [
    "MAX_SPEED_MPS",
    "MAX_YAW_RATE_RPS",
    "MIN_STEP_S",
    "check_motion",
    "check_motion_limits",
    "check_row_motion",
    "check_traverse_motion",
]

#: Default maximum odometry speed, m/s: generous for ground robots (the real Jackal log in the shared data peaks
#: at 2.0 m/s, the TurtleBot log at 0.5 m/s); a car or a drone log needs a higher limit.
MAX_SPEED_MPS = 5.0
#: Default maximum odometry yaw rate, rad/s: one turn a second, above what wheeled bases turn on the spot (the
#: real Jackal log peaks at 1.6 rad/s, the TurtleBot log at 1.0 rad/s), while a heading reset of more than 0.3 rad
#: between two messages exceeds it.
MAX_YAW_RATE_RPS = 2.0 * math.pi
#: Speed and yaw rate are measured over at least this span (s).
MIN_STEP_S = 0.05


def check_motion_limits(max_speed: float | None, max_yaw_rate: float | None) -> tuple[float, float]:
    """Both limits as positive floats (``inf`` for None: no check); anything else is a ConfigError."""
    out = []
    for name, value in (("max_speed", max_speed), ("max_yaw_rate", max_yaw_rate)):
        if value is None:
            out.append(math.inf)
            continue
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = math.nan
        if isinstance(value, bool) or not v > 0:  # rejects NaN too
            unit = "m/s" if name == "max_speed" else "rad/s"
            raise ConfigError(f"argument '{name}': expected a positive number of {unit} (inf: no limit), got {value!r}")
        out.append(v)
    return out[0], out[1]


def _first_too_fast(
    dt: np.ndarray, dist: np.ndarray, turn: np.ndarray, max_speed: float, max_yaw_rate: float, say_counted: bool
) -> tuple[int, str] | None:
    """The first step (index into the (K,) arrays) faster than either limit and what it did, or None.

    ``dt`` s, ``dist`` m and ``turn`` rad per step; a step shorter than :data:`MIN_STEP_S` counts as that long
    (``say_counted``: the description says so).
    """
    span = np.maximum(dt, MIN_STEP_S)
    fast = (dist / span > max_speed) | (turn / span > max_yaw_rate)
    if not fast.any():
        return None
    i = int(np.argmax(fast))
    counted = f"counted as {MIN_STEP_S:g} s: " if say_counted and dt[i] < MIN_STEP_S else ""
    if dist[i] / span[i] > max_speed:
        rate = f"{dist[i] / span[i]:.4g} m/s; limit max_speed = {max_speed:g}"
        return i, f"moves {dist[i]:.3f} m in {dt[i]:.3f} s ({counted}{rate})"
    rate = f"{turn[i] / span[i]:.4g} rad/s; limit max_yaw_rate = {max_yaw_rate:g}"
    return i, f"turns {turn[i]:.3f} rad in {dt[i]:.3f} s ({counted}{rate})"


def check_motion(path: object, series: PoseSeries, max_speed: float, max_yaw_rate: float) -> None:
    """Raise a DataError naming the first message of ``series`` that moves faster than either limit.

    Parameters
    ----------
    path : path-like
        The bag, for the message.
    series : PoseSeries
        The odometry topic's poses, stamps strictly increasing.
    max_speed : float
        m/s; ``inf`` disables the check.
    max_yaw_rate : float
        rad/s; ``inf`` disables the check.
    """
    if len(series) < 2 or (math.isinf(max_speed) and math.isinf(max_yaw_rate)):
        return
    xyyaw = series.xyyaw
    t = np.asarray(series.stamps_ns, dtype=np.int64)
    # each message against the latest one at least MIN_STEP_S earlier (the first message near the start)
    back = np.maximum(np.searchsorted(t, t - int(round(MIN_STEP_S * NS)), side="right") - 1, 0)[1:]
    dt = (t[1:] - t[back]) / NS
    dist = np.hypot(xyyaw[1:, 0] - xyyaw[back, 0], xyyaw[1:, 1] - xyyaw[back, 1])
    turn = np.abs(wrap_angle(xyyaw[1:, 2] - xyyaw[back, 2]))
    found = _first_too_fast(dt, dist, turn, max_speed, max_yaw_rate, say_counted=True)
    if found is None:
        return
    i, what = found
    k, j = i + 1, int(back[i])
    raise DataError(
        f"{path}: topic {series.topic!r} message {k} (stamp {int(t[k]) / NS:.9f} s) {what} since "
        f"message {j}; a glitch or a reset of the odometry frame? Split the log there, or raise the limit if "
        f"the robot really moves this fast"
    )


def check_row_motion(
    source: object,
    what: str,
    used_ns: np.ndarray,
    xyyaw: np.ndarray,
    max_speed: float,
    max_yaw_rate: float,
) -> None:
    """Raise a DataError naming the first row whose odometry moves faster than either limit since the row before.

    Parameters
    ----------
    source : path-like
        The bag or traverse file, for the message.
    what : str
        The odometry topic or field, for the message.
    used_ns : ndarray, shape (N,), int64
        Stamp of the sample each row's pose comes from, ns, non-decreasing (rows holding one message share it).
    xyyaw : ndarray, shape (N, 3)
        The rows' odometry poses (x m, y m, yaw rad).
    max_speed, max_yaw_rate : float
        m/s and rad/s; ``inf`` disables that check.
    """
    if len(xyyaw) < 2 or (math.isinf(max_speed) and math.isinf(max_yaw_rate)):
        return
    t = np.asarray(used_ns, dtype=np.int64)
    dt = np.diff(t) / NS
    d = np.diff(xyyaw, axis=0)
    dist = np.hypot(d[:, 0], d[:, 1])
    turn = np.abs(wrap_angle(d[:, 2]))
    found = _first_too_fast(dt, dist, turn, max_speed, max_yaw_rate, say_counted=False)
    if found is None:
        return
    i, what_moves = found
    raise DataError(
        f"{source}: {what} at row {i + 1} (stamp {int(t[i + 1]) / NS:.9f} s) {what_moves} since row {i}; a glitch, a "
        "reset of the odometry frame or a gap? Split the log there, or raise the limit if the robot really moves "
        "this fast"
    )


def check_traverse_motion(traverse: Any, max_speed: float | None = None, max_yaw_rate: float | None = None) -> None:
    """:func:`check_row_motion` on a traverse's ``odom_xyyaw`` over its ``times_s``.

    A limit left None is the one the traverse's extraction recorded (``metadata["max_speed"]``,
    ``["max_yaw_rate"]``), else the default.
    """
    from vprfuse.datasets.bags.stamps import seconds_to_ns

    meta = getattr(traverse, "metadata", {}) or {}
    speed = max_speed if max_speed is not None else meta.get("max_speed", MAX_SPEED_MPS)
    yaw = max_yaw_rate if max_yaw_rate is not None else meta.get("max_yaw_rate", MAX_YAW_RATE_RPS)
    try:
        limits = check_motion_limits(speed, yaw)
    except ConfigError as exc:
        raise DataError(f"{traverse.source}: field 'metadata_json' records a bad odometry limit ({exc})") from None
    t = np.asarray(traverse.times_s, dtype=np.float64)
    base = 0.0 if t.size == 0 or t[0] >= 0 else float(t[0])  # stamps may be negative: then relative to the first
    used = seconds_to_ns(t - base)
    check_row_motion(traverse.source, "field 'odom_xyyaw'", used, traverse.odom_xyyaw, *limits)
