"""The odometry noise model every localizer shares: per-step covariance from a model or from the log's covariance.

``VPRObservations.odom_covariance`` has one meaning everywhere: the covariance of the odometry *pose* (x, y, yaw)
in the odometry frame, as ``nav_msgs/Odometry`` publishes it. For a drifting odometry it grows along the log; the
noise of one step is then the growth ``C_k - C_{k-1}``, rotated into the frame of the step's start pose. Many
drivers publish a constant covariance instead, which says nothing about drift; ``"auto"`` detects that and falls
back to the model ``sigma = sigma0 + sigma_per_m * step_length``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from vprfuse.errors import ConfigError, DataError
from vprfuse.fusion.core import se2

__all__ = ["CovarianceMode", "OdometryNoise", "cumulative_covariance", "relative_covariance", "step_covariance"]

CovarianceMode = Literal["auto", "cumulative", "per-step", "ignore"]


@dataclass(frozen=True)
class OdometryNoise:
    """Noise of one wheel-odometry step, in the frame of the step's start pose.

    Parameters
    ----------
    sigma0 : tuple of 3 float
        Per-step floor (x m, y m, yaw rad).
    sigma_per_m : tuple of 3 float
        Added per metre of the step (m/m, m/m, rad/m).
    covariance_mode : {"auto", "cumulative", "per-step", "ignore"}
        How the log's ``odom_covariance`` is read when present. ``"cumulative"``: the pose covariance of a drifting
        odometry (step noise = PSD part of its growth); ``"per-step"``: already the covariance of each step (for
        odometry sources that publish it that way); ``"auto"``: cumulative when its trace never shrinks and grows
        over the log, else ignored; ``"ignore"``: always the model. With a covariance, ``sigma0**2`` is added as a
        floor.
    bias_sigma : tuple of 2 float
        Prior sigma of the bias that ``GraphConfig.odometry_bias`` estimates: scale error (dimensionless) and
        heading-rate error (rad/m). The defaults, 3 % and 0.57 deg/m, are wider than wheel odometry usually errs.
    bias_walk : tuple of 2 float
        How fast that bias may change: sigma per square-root metre (1/sqrt(m), rad/m/sqrt(m)).
    """

    sigma0: tuple[float, float, float] = (0.005, 0.005, 0.002)
    sigma_per_m: tuple[float, float, float] = (0.02, 0.01, 0.01)
    covariance_mode: CovarianceMode = "auto"
    bias_sigma: tuple[float, float] = (0.03, 0.01)
    bias_walk: tuple[float, float] = (0.002, 0.0005)

    def validate(self) -> None:
        """Raise :class:`~vprfuse.errors.ConfigError` naming the first bad field."""
        for name, size, what, least in (
            ("sigma0", 3, "3 non-negative numbers (x, y, yaw)", 0.0),
            ("sigma_per_m", 3, "3 non-negative numbers (x, y, yaw)", 0.0),
            ("bias_sigma", 2, "2 positive numbers (scale, heading rate)", None),
            ("bias_walk", 2, "2 non-negative numbers (scale, heading rate)", 0.0),
        ):
            given = getattr(self, name)
            try:
                v = np.asarray(given, dtype=np.float64)
            except (TypeError, ValueError):
                raise ConfigError(f"config: odometry field '{name}' must be {what}, got {given!r}") from None
            bad = v.shape != (size,) or not np.all(np.isfinite(v))
            if bad or (np.any(v < least) if least is not None else np.any(v <= 0)):
                raise ConfigError(f"config: odometry field '{name}' must be {what}, got {v.tolist()}")
        if self.covariance_mode not in ("auto", "cumulative", "per-step", "ignore"):
            raise ConfigError(
                "config: odometry field 'covariance_mode' must be one of auto, cumulative, per-step, ignore; "
                f"got {self.covariance_mode!r}"
            )


def _resolve_mode(cov: np.ndarray | None, mode: str) -> str:
    if cov is None:
        return "ignore"
    if mode == "auto":
        tr = np.trace(cov, axis1=1, axis2=2)
        grows = len(tr) > 1 and tr[-1] > tr[0] and bool(np.all(np.diff(tr) >= -1e-12))
        return "cumulative" if grows else "ignore"
    return mode


def step_covariance(
    odom_xyyaw: np.ndarray, odom_covariance: np.ndarray | None, noise: OdometryNoise = OdometryNoise()
) -> tuple[np.ndarray, str]:
    """Covariance of each odometry step (frame k-1 to k) in the frame of frame k-1, and where it came from.

    Parameters
    ----------
    odom_xyyaw : ndarray, shape (N, 3)
        Odometry poses (x m, y m, yaw rad).
    odom_covariance : ndarray, shape (N, 3, 3), optional
        The log's odometry pose covariance (see the module docstring).
    noise : OdometryNoise

    Returns
    -------
    q : ndarray, shape (N, 3, 3)
        ``q[k]`` is the covariance of the step into frame k; ``q[0]`` is zero.
    source : str
        ``"model"`` or ``"covariance:<mode>"``.

    Raises
    ------
    DataError
        A per-step covariance that is not symmetric positive semi-definite.
    """
    noise.validate()
    odom = np.asarray(odom_xyyaw, dtype=np.float64)
    n = len(odom)
    q = np.zeros((n, 3, 3))
    sigma0 = np.asarray(noise.sigma0, dtype=np.float64)
    mode = _resolve_mode(odom_covariance, noise.covariance_mode)
    if mode == "ignore":
        step = np.zeros(n)
        step[1:] = np.linalg.norm(np.diff(odom[:, :2], axis=0), axis=1)
        sig = sigma0[None, :] + np.asarray(noise.sigma_per_m)[None, :] * step[:, None]
        q[:, [0, 1, 2], [0, 1, 2]] = sig**2
        q[0] = 0.0
        return q, "model"
    cov = np.asarray(odom_covariance, dtype=np.float64)
    if mode == "per-step":
        step_cov = cov[1:]
        sym = 0.5 * (step_cov + np.swapaxes(step_cov, -1, -2))
        if not np.allclose(step_cov, sym, atol=1e-12, rtol=1e-6) or np.any(np.linalg.eigvalsh(sym) < -1e-12):
            raise DataError("observations: field 'odom_covariance' (per-step) must be symmetric positive semi-definite")
    else:
        delta = cov[1:] - cov[:-1]
        delta = 0.5 * (delta + np.swapaxes(delta, -1, -2))
        w, v = np.linalg.eigh(delta)
        growth = (v * np.clip(w, 0.0, None)[:, None, :]) @ np.swapaxes(v, -1, -2)
        # odometry frame -> frame of the step's start pose (a rotation: translation does not enter a covariance)
        rot = se2.adjoint(np.column_stack([np.zeros((n - 1, 2)), odom[:-1, 2]]))
        step_cov = np.swapaxes(rot, -1, -2) @ growth @ rot
    q[1:] = step_cov + np.diag(sigma0**2)[None]
    return q, f"covariance:{mode}"


def cumulative_covariance(odom_xyyaw: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Running sum of each step's noise mapped to the odometry frame, shape (N, 3, 3) (see relative_covariance)."""
    return np.cumsum(se2.transform_covariance(se2.adjoint(odom_xyyaw), q), axis=0)


def relative_covariance(odom_xyyaw: np.ndarray, cum: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Covariance of the composed odometry from frame a to frame c, in the frame of c, shape (M, 3, 3).

    Step j's noise e_j (right perturbation, frame j) moves every later pose by Exp(Ad(odom_j) e_j) on the left, so
    to first order the relative pose a -> c carries Ad(odom_c)^-1 [sum_{a<j<=c} Ad(odom_j) Q_j Ad(odom_j)^T]
    Ad(odom_c)^-T: a difference of one running sum ``cum`` (:func:`cumulative_covariance`), hence vectorised.
    """
    ad_inv = se2.adjoint(se2.inverse(odom_xyyaw[c]))
    return se2.transform_covariance(ad_inv, cum[c] - cum[a])
