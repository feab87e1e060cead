"""Planar poses (x m, y m, yaw rad) as numpy arrays, vectorised, in GTSAM's ``Pose2`` conventions.

Tangent order (x, y, theta) and right perturbation, so a covariance computed here can be handed to a GTSAM noise
model unchanged. Every function broadcasts over leading dimensions: poses have shape (..., 3).
"""

from __future__ import annotations

import numpy as np

from vprfuse.angles import wrap_angle  # re-exported: the one definition, importable by every layer

__all__ = [
    "adjoint",
    "between",
    "compose",
    "increments",
    "inverse",
    "transform_covariance",
    "wrap_angle",
]


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` (GTSAM ``Pose2.compose``), shapes (..., 3) broadcasting."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 * b`` (GTSAM ``Pose2.between``), shapes (..., 3) broadcasting."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def inverse(p: np.ndarray) -> np.ndarray:
    """``p^-1``, shape (..., 3)."""
    return between(p, np.zeros_like(np.asarray(p, dtype=np.float64)))


def increments(poses: np.ndarray) -> np.ndarray:
    """Body-frame steps between consecutive poses, ``between(poses[k-1], poses[k])``, shape (N-1, 3)."""
    poses = np.asarray(poses, dtype=np.float64)
    return between(poses[:-1], poses[1:])


def adjoint(p: np.ndarray) -> np.ndarray:
    """GTSAM ``Pose2.AdjointMap`` of poses (..., 3), shape (..., 3, 3)."""
    p = np.asarray(p, dtype=np.float64)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    ad = np.zeros(p.shape[:-1] + (3, 3))
    ad[..., 0, 0], ad[..., 0, 1], ad[..., 0, 2] = c, -s, p[..., 1]
    ad[..., 1, 0], ad[..., 1, 1], ad[..., 1, 2] = s, c, -p[..., 0]
    ad[..., 2, 2] = 1.0
    return ad


def transform_covariance(ad: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``ad @ cov @ ad^T`` over leading dimensions, shapes (..., 3, 3)."""
    return ad @ cov @ np.swapaxes(ad, -1, -2)
