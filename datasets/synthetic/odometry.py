"""Wheel odometry: simulated from ground truth with realistic errors, and integrated from body-frame steps (the one
dead reckoning that :mod:`vprfuse.fusion.evaluation.simulation` uses too)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vprfuse.angles import wrap_angle
from vprfuse.errors import ConfigError

__all__ = ["dead_reckon", "simulate_wheel_odometry"]


def simulate_wheel_odometry(
    gt_xyyaw: np.ndarray,
    rng: np.random.Generator,
    scale_error: float | None = None,
    yaw_scale_error: float | None = None,
    heading_drift_rad_per_m: float | None = None,
    step_noise: float = 0.02,
    yaw_noise_rad_per_sqrt_m: float = 0.002,
) -> tuple[np.ndarray, dict[str, float]]:
    """Integrate wheel odometry with realistic errors from ground-truth poses.

    Each step's body-frame motion ``(dx, dy, dyaw)`` between consecutive ground-truth poses is corrupted as
    ``dx' = dx (1 + k + e)``, ``dy' = dy (1 + k)``, ``dyaw' = dyaw (1 + k_yaw) + b |dx| + n`` and composed from
    the identity, so the odometry frame starts at (0, 0, 0) at the first frame.

    Parameters
    ----------
    gt_xyyaw : ndarray, shape (N, 3)
        Ground-truth poses (m, m, rad), map frame.
    rng : numpy.random.Generator
    scale_error : float, optional
        Distance scale error ``k``; default a random sign times U(0.01, 0.02) (wheel radius error 1-2 %).
    yaw_scale_error : float, optional
        Turn-rate scale error ``k_yaw``; default a random sign times U(0.01, 0.04) (skid steering).
    heading_drift_rad_per_m : float, optional
        Heading bias per metre driven ``b``; default a random sign times U(0.1, 0.4) deg/m.
    step_noise : float
        Relative standard deviation ``e`` of each step's distance (white; 2 %).
    yaw_noise_rad_per_sqrt_m : float
        Heading random walk ``n ~ N(0, (sigma sqrt|dx|)^2)``.

    Returns
    -------
    odom_xyyaw : ndarray, shape (N, 3)
        Odometry-frame poses (m, m, rad wrapped to [-pi, pi)).
    params : dict
        The error parameters drawn (``scale_error``, ``yaw_scale_error``, ``heading_drift_deg_per_m``).
    """
    gt = np.asarray(gt_xyyaw, dtype=np.float64)
    if gt.ndim != 2 or gt.shape[1] != 3 or len(gt) < 1:
        raise ConfigError(f"argument 'gt_xyyaw': expected shape (N, 3) with N >= 1, got {gt.shape}")

    def signed(lo: float, hi: float) -> float:
        return float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi))

    k = signed(0.01, 0.02) if scale_error is None else float(scale_error)
    k_yaw = signed(0.01, 0.04) if yaw_scale_error is None else float(yaw_scale_error)
    b = signed(np.deg2rad(0.1), np.deg2rad(0.4)) if heading_drift_rad_per_m is None else float(heading_drift_rad_per_m)
    dxy = np.diff(gt[:, :2], axis=0)
    c, s = np.cos(gt[:-1, 2]), np.sin(gt[:-1, 2])
    dx = c * dxy[:, 0] + s * dxy[:, 1]
    dy = -s * dxy[:, 0] + c * dxy[:, 1]
    dyaw = wrap_angle(np.diff(gt[:, 2]))
    m = len(dx)
    dx_o = dx * (1.0 + k + step_noise * rng.standard_normal(m))
    dy_o = dy * (1.0 + k)
    yaw_walk = yaw_noise_rad_per_sqrt_m * np.sqrt(np.abs(dx)) * rng.standard_normal(m)
    dyaw_o = dyaw * (1.0 + k_yaw) + b * np.abs(dx) + yaw_walk
    odom = dead_reckon(np.column_stack([dx_o, dy_o, dyaw_o]))
    return odom, {"scale_error": k, "yaw_scale_error": k_yaw, "heading_drift_deg_per_m": float(np.rad2deg(b))}


def dead_reckon(steps: np.ndarray, origin: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Odometry poses from body-frame steps: each step composed onto the pose before it, from ``origin``.

    Parameters
    ----------
    steps : ndarray, shape (M, 3)
        Body-frame steps ``(dx m, dy m, dyaw rad)``, each in the frame of the pose it starts from.
    origin : sequence of 3 float
        The first pose ``(x m, y m, yaw rad)``.

    Returns
    -------
    ndarray, shape (M + 1, 3)
        Poses ``(x m, y m, yaw rad)``, yaw wrapped to [-pi, pi). Headings are summed unwrapped before the
        positions are integrated, so a long drive accumulates no wrapping error.
    """
    steps = np.asarray(steps, dtype=np.float64)
    yaw = origin[2] + np.concatenate([[0.0], np.cumsum(steps[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    x = origin[0] + np.concatenate([[0.0], np.cumsum(c * steps[:, 0] - s * steps[:, 1])])
    y = origin[1] + np.concatenate([[0.0], np.cumsum(s * steps[:, 0] + c * steps[:, 1])])
    return np.column_stack([x, y, wrap_angle(yaw)])
