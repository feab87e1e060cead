"""Wheel odometry with a slowly varying bias: a scale error ``s`` and a heading-rate error ``h`` (rad/m).

A step measured as ``(dx, dy, dtheta)`` over a path of length ``L`` was truly ``((1 + s) dx, (1 + s) dy,
dtheta + h L)``. Real wheel odometry errs this way (a wrong wheel radius, unequal wheels, a gyro's offset): its
error is systematic, so it grows with distance faster than the random walk of
:class:`~vprfuse.fusion.core.noise.OdometryNoise` allows, and a causal estimate that trusts the random walk lags its
fixes with a sigma far too small. The bias ``b = (s, h)`` is a state of the causal graph
(:mod:`~vprfuse.fusion.core.causal`, ``GraphConfig.odometry_bias``): one per keyframe, with a prior at the anchor
and a random walk between keyframes.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, X

from vprfuse.fusion.core import se2

__all__ = ["bias_factor", "bias_walk_factor", "corrected_odometry", "corrected_relative", "corrected_relative_jacobian"]


def corrected_relative(steps: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """Poses relative to the start after each of ``steps`` (M, 3), the bias removed, shape (M, 3).

    Parameters
    ----------
    steps : ndarray, shape (M, 3)
        Consecutive odometry steps (dx m, dy m, dtheta rad), each in the frame of its start.
    bias : ndarray, shape (2,) or (M, 2)
        Scale error (dimensionless) and heading-rate error (rad/m), for all steps or for each.
    """
    b = np.asarray(bias, dtype=np.float64)
    s, h = (b[0], b[1]) if b.ndim == 1 else (b[:, 0], b[:, 1])
    length = np.hypot(steps[:, 0], steps[:, 1])
    heading = np.cumsum(steps[:, 2] + h * length)
    before = np.concatenate([[0.0], heading[:-1]])  # the heading each step starts from
    c, sn = np.cos(before), np.sin(before)
    t = np.reshape(1.0 + s, (-1, 1)) * steps[:, :2]
    xy = np.cumsum(np.column_stack([c * t[:, 0] - sn * t[:, 1], sn * t[:, 0] + c * t[:, 1]]), axis=0)
    return np.column_stack([xy, heading])


def corrected_relative_jacobian(steps: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """d(position of :func:`corrected_relative`)/d(bias), shape (M, 2, 2): rows x, y; columns s, h."""
    s, h = float(bias[0]), float(bias[1])
    length = np.hypot(steps[:, 0], steps[:, 1])
    heading = np.cumsum(steps[:, 2] + h * length)
    before = np.concatenate([[0.0], heading[:-1]])
    travelled_before = np.concatenate([[0.0], np.cumsum(length)[:-1]])  # d(before)/dh
    c, sn = np.cos(before), np.sin(before)
    rotated = np.column_stack([c * steps[:, 0] - sn * steps[:, 1], sn * steps[:, 0] + c * steps[:, 1]])
    d_s = np.cumsum(rotated, axis=0)
    # d/dh of R(before) t: the same vector turned by 90 degrees, times d(before)/dh
    d_h = np.cumsum((1.0 + s) * travelled_before[:, None] * np.column_stack([-rotated[:, 1], rotated[:, 0]]), axis=0)
    return np.stack([d_s, d_h], axis=2)


def bias_factor(a: int, c: int, steps: np.ndarray, model: gtsam.noiseModel.Base, bias_of: int | None = None) -> Any:
    """The odometry from frame ``a`` to frame ``c``, the bias removed: a factor on ``X(a)``, ``X(c)`` and
    ``B(bias_of)`` (default ``B(a)``).

    The error is ``Log(D(b)^-1 X_a^-1 X_c)`` with ``D(b)`` the composed, corrected ``steps`` (M, 3) from ``a`` to
    ``c`` (:func:`corrected_relative`); ``model`` is the composed odometry noise. A Python factor, with GTSAM's own
    Jacobians of ``between`` and ``Logmap`` chained to the bias's.
    """
    keys = [X(a), X(c), B(a if bias_of is None else bias_of)]
    travelled = float(np.sum(np.hypot(steps[:, 0], steps[:, 1])))
    one = len(steps) == 1  # the batch graph's case: D and its bias derivative in closed form, no cumulative sums
    dx, dy, dth = (float(v) for v in steps[0])

    def corrected(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """D (3,) and dD/db (3, 2) in D's own tangent space (the position part rotated into D's frame)."""
        if one:
            d = np.array([(1.0 + b[0]) * dx, (1.0 + b[0]) * dy, dth + b[1] * travelled])
            dxy = np.array([[dx, 0.0], [dy, 0.0]])
        else:
            d, dxy = corrected_relative(steps, b)[-1], corrected_relative_jacobian(steps, b)[-1]
        c_, s_ = np.cos(d[2]), np.sin(d[2])
        return d, np.vstack([np.array([[c_, s_], [-s_, c_]]) @ dxy, [0.0, travelled]])

    def evaluate(this: Any, values: gtsam.Values, jacobians: list[np.ndarray] | None) -> np.ndarray:
        xa, xc, b = values.atPose2(keys[0]), values.atPose2(keys[1]), np.asarray(values.atPoint2(keys[2]))
        d, d_tangent = corrected(b)
        h_ta, h_tc, h_ed, h_et, h_log = (np.zeros((3, 3), order="F") for _ in range(5))
        e = gtsam.Pose2(*d).between(xa.between(xc, h_ta, h_tc), h_ed, h_et)
        err = gtsam.Pose2.Logmap(e, h_log)
        if jacobians is not None:
            chain = h_log @ h_et
            jacobians[0] = chain @ h_ta
            jacobians[1] = chain @ h_tc
            jacobians[2] = h_log @ h_ed @ d_tangent
        return err

    return gtsam.CustomFactor(model, keys, evaluate)


def corrected_odometry(odom_xyyaw: np.ndarray, bias_frames: np.ndarray, bias: np.ndarray, f0: int) -> np.ndarray:
    """The odometry poses (N, 3) with each step from frame ``f0`` on corrected by the bias of the latest of
    ``bias_frames`` (ascending, the first ``f0``) at or before its start, ``bias`` (K, 2) one row per bias frame;
    frames before ``f0`` as given."""
    steps = se2.between(odom_xyyaw[f0:-1], odom_xyyaw[f0 + 1 :])
    owner = np.searchsorted(bias_frames, np.arange(f0, len(odom_xyyaw) - 1), side="right") - 1
    out = np.array(odom_xyyaw, dtype=np.float64, copy=True)
    if len(steps):
        out[f0 + 1 :] = se2.compose(
            np.repeat(odom_xyyaw[f0][None], len(steps), 0), corrected_relative(steps, bias[owner])
        )
    return out


def bias_walk_factor(a: int, c: int, distance_m: float, walk: np.ndarray | tuple[float, float]) -> Any:
    """The random walk of the bias from keyframe ``a`` to ``c``, ``distance_m`` apart along the odometry; ``walk``
    (2,): sigma per square-root metre of the scale and of the heading rate."""
    sigmas = np.maximum(np.asarray(walk, dtype=np.float64) * np.sqrt(max(distance_m, 0.0)), 1e-9)
    return gtsam.BetweenFactorPoint2(B(a), B(c), np.zeros(2), gtsam.noiseModel.Diagonal.Sigmas(sigmas))
