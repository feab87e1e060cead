"""The Kalman-filter view of the localizer: an EKF on (x, y, θ) with gated VPR position fixes and an RTS smoother.

The filter reads a :class:`vprfuse.fusion.core.observations.VPRObservations` and returns a :class:`vprfuse.fusion.core.observations.Estimate`,
so it is compared with the factor graph (:mod:`vprfuse.fusion.core.graph`) on exactly the same input.

Model
-----
* State ``(x m, y m, θ rad)`` in the map frame, covariance ``P`` (3×3).
* Motion: the body-frame odometry increment ``u_k = Pose2(odom[k-1]).between(Pose2(odom[k]))`` composed onto the
  state (SE(2) ``x ⊕ u``). x and P are propagated here with the motion Jacobians, because filterpy's
  ``predict`` assumes a linear ``F·x + B·u`` model (``../shared/spec/library-facts.md`` §5).
* Process noise per step: ``σ_i = σ0_i + k_i·d`` (along, lateral, yaw) in the body frame, ``d`` the step length,
  or the log's own odometry covariance (see :class:`EKFConfig`).
* VPR fix: ``z = obs.match_xyyaw[k, :2]`` (the matched reference position), ``R = σ_fix² I`` with ``σ_fix`` tied to
  ``obs.tolerance_m``; applied with filterpy's ``ExtendedKalmanFilter.update``; θ is wrapped afterwards.
* Gates: a verdict gate (``"monitor"`` etc.) and/or a χ² innovation test computed *before* the update
  (``d² = yᵀS⁻¹y``, ``y = z − Hx``, ``S = HPHᵀ + R``; filterpy computes ``mahalanobis`` inside ``update``, too late).
* Initialisation at the first fix the verdict gate accepts (the χ² gate cannot test before there is a state):
  position from the fix, heading from the matched reference pose's yaw, ``P = diag(σ_fix², σ_fix², σ_θ0²)``.
  Earlier frames are not localized (NaN pose). A lockout guard re-anchors a filter whose χ² gate has rejected many
  fixes in a row (see :class:`EKFConfig`), which also undoes an initialisation on an outlier.
* Smoothing: an RTS smoother over stored priors (filterpy's smoothers ignore control inputs and have no EKF
  variant, §5 of the facts) over the localized span; it never extends the estimate before the first fix.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2 as _chi2

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.observations import Estimate, VPRObservations

__all__ = [
    "EKF_POLICIES",
    "EKFConfig",
    "EKFPolicy",
    "available_ekf_policies",
    "innovation_chi2",
    "localize_ekf",
    "motion_jacobians",
    "odometry_increments",
    "rts_smooth",
    "wrap_angle",
]

_H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class EKFPolicy:
    """How the filter decides which VPR fixes to use.

    Parameters
    ----------
    name : str
        Registry name, e.g. ``"ekf-gated+chi2"``.
    gate : str
        Verdict key of :attr:`VPRObservations.verdicts` a fix must pass (``"vpr"`` accepts everything).
    chi2 : bool
        Whether a fix must also pass the χ² innovation gate.
    smooth : bool
        Whether the RTS smoother runs after the forward pass (the ``+rts`` names).
    """

    name: str
    gate: str
    chi2: bool
    smooth: bool = False


EKF_POLICIES: dict[str, EKFPolicy] = {
    "ekf-ungated": EKFPolicy("ekf-ungated", "vpr", False),
    "ekf-gated": EKFPolicy("ekf-gated", "monitor", False),
    "ekf-chi2": EKFPolicy("ekf-chi2", "vpr", True),
    "ekf-gated+chi2": EKFPolicy("ekf-gated+chi2", "monitor", True),
    # ground-truth gate: the best any gate can do, a reference row for tables
    "ekf-oracle": EKFPolicy("ekf-oracle", "oracle", False),
}
"""Registry of the filter policies (base names). Each also runs smoothed: ``smooth=True`` or the name with a
``+rts`` suffix (``"ekf-gated+chi2+rts"``)."""

_RTS = "+rts"


def available_ekf_policies() -> list[str]:
    """Every name :func:`localize_ekf` accepts as ``policy``: the base names and their ``+rts`` forms, sorted."""
    return sorted([*EKF_POLICIES, *(name + _RTS for name in EKF_POLICIES)])


@dataclass(frozen=True)
class EKFConfig:
    """Noise, gating and initialisation settings of :func:`localize_ekf`.

    Parameters
    ----------
    fix_sigma_m : float or None
        1-σ of a VPR position fix per axis, metres. ``None``: ``fix_sigma_scale * obs.tolerance_m`` (a fix within
        tolerance is a position good to about the tolerance; facts §8 recommend σ near it).
    fix_sigma_scale : float
        Multiplier of ``obs.tolerance_m`` when ``fix_sigma_m`` is None.
    odom_sigma0 : tuple of 3 floats
        Constant per-step odometry noise (along m, lateral m, yaw rad) in the body frame.
    odom_sigma_per_m : tuple of 3 floats
        Odometry noise growth per metre of the step (along m/m, lateral m/m, yaw rad/m): ``σ = σ0 + k·d``.
    odom_covariance_mode : {"auto", "cumulative", "per-step", "ignore"}
        How ``obs.odom_covariance`` (when present) sets the process noise. ``"cumulative"``: it is the pose
        covariance of a drifting odometry, the step noise is the PSD part of ``C_k − C_{k−1}`` rotated into the body
        frame. ``"per-step"``: ``C_k`` is the body-frame covariance of the increment ``k−1 → k``. ``"auto"``:
        cumulative when the covariance trace grows over the log, else ignored (many drivers publish a constant
        pose covariance, e.g. the Jackal log in ``../shared/data``, which says nothing about drift). ``"ignore"``:
        always the ``σ0 + k·d`` model. With a covariance the ``σ0`` variance is added as a floor.
    init_heading_sigma_rad : float
        1-σ of the initial heading, taken from the matched reference pose's yaw (the query is assumed to travel the
        reference route in the same direction). The initial position σ is ``σ_fix``; cross terms are zero.
    chi2_probability : float
        Acceptance probability of the χ² gate (df = 2): 0.99 gives the threshold 9.210.
    lockout_rejections : int
        Lockout guard: after this many *consecutive* χ² rejections of fixes that passed the verdict gate, the filter
        is assumed lost. Its position covariance is then inflated by ``|y|² I`` (y the current innovation, so the
        current fix now passes with ``d² < 1``) and its heading variance by ``lockout_heading_sigma_rad²``; the fix
        is then applied. 0 disables the guard.
    lockout_heading_sigma_rad : float
        Heading 1-σ added at a lockout reset, rad.
    update_backend : {"filterpy", "numpy"}
        ``"filterpy"``: ``ExtendedKalmanFilter.update``; ``"numpy"``: the same Joseph-form update written out here
        (same numbers to rounding, faster; the benchmark compares them).
    """

    fix_sigma_m: float | None = None
    fix_sigma_scale: float = 1.0
    odom_sigma0: tuple[float, float, float] = (0.005, 0.005, 0.002)
    odom_sigma_per_m: tuple[float, float, float] = (0.02, 0.01, 0.008)
    odom_covariance_mode: str = "auto"
    init_heading_sigma_rad: float = 0.2
    chi2_probability: float = 0.99
    lockout_rejections: int = 10
    lockout_heading_sigma_rad: float = 0.2
    update_backend: str = "filterpy"

    def validate(self) -> None:
        """Raise :class:`VprfuseError` naming the first bad field."""
        if self.fix_sigma_m is not None and not (math.isfinite(self.fix_sigma_m) and self.fix_sigma_m > 0):
            raise VprfuseError(f"config: field 'fix_sigma_m' must be a positive number of metres, got {self.fix_sigma_m}")
        if not (math.isfinite(self.fix_sigma_scale) and self.fix_sigma_scale > 0):
            raise VprfuseError(f"config: field 'fix_sigma_scale' must be positive, got {self.fix_sigma_scale}")
        for name in ("odom_sigma0", "odom_sigma_per_m"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise VprfuseError(
                    f"config: field '{name}' must be 3 non-negative numbers (along, lateral, yaw), got {v.tolist()}"
                )
        if self.odom_covariance_mode not in ("auto", "cumulative", "per-step", "ignore"):
            raise VprfuseError(
                "config: field 'odom_covariance_mode' must be one of auto, cumulative, per-step, ignore; "
                f"got {self.odom_covariance_mode!r}"
            )
        if not (math.isfinite(self.init_heading_sigma_rad) and self.init_heading_sigma_rad > 0):
            raise VprfuseError(f"config: field 'init_heading_sigma_rad' must be > 0, got {self.init_heading_sigma_rad}")
        if not (0.0 < self.chi2_probability < 1.0):
            raise VprfuseError(f"config: field 'chi2_probability' must lie in (0, 1), got {self.chi2_probability}")
        if int(self.lockout_rejections) != self.lockout_rejections or self.lockout_rejections < 0:
            raise VprfuseError(f"config: field 'lockout_rejections' must be an int >= 0, got {self.lockout_rejections}")
        if not (math.isfinite(self.lockout_heading_sigma_rad) and self.lockout_heading_sigma_rad >= 0):
            raise VprfuseError(
                f"config: field 'lockout_heading_sigma_rad' must be >= 0, got {self.lockout_heading_sigma_rad}"
            )
        if self.update_backend not in ("filterpy", "numpy"):
            raise VprfuseError(f"config: field 'update_backend' must be filterpy or numpy, got {self.update_backend!r}")

    @property
    def chi2_threshold(self) -> float:
        """χ² (df = 2) acceptance threshold on d² for ``chi2_probability``."""
        return float(_chi2.ppf(self.chi2_probability, df=2))


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles (rad) into [−π, π); a float in gives a float out."""
    if np.ndim(a) == 0:
        return (float(a) + math.pi) % (2.0 * math.pi) - math.pi
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def odometry_increments(odom_xyyaw: np.ndarray) -> np.ndarray:
    """Body-frame odometry increments, ``Pose2(odom[k-1]).between(Pose2(odom[k]))``.

    Parameters
    ----------
    odom_xyyaw : ndarray, shape (N, 3)
        Odometry poses (x m, y m, yaw rad).

    Returns
    -------
    ndarray, shape (N-1, 3)
        ``(dx m, dy m, dθ rad)`` of each step in the frame of its start pose; dθ wrapped to [−π, π).
    """
    odom = np.asarray(odom_xyyaw, dtype=np.float64)
    d = np.diff(odom[:, :2], axis=0)
    c, s = np.cos(odom[:-1, 2]), np.sin(odom[:-1, 2])
    out = np.empty((len(d), 3))
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2] = wrap_angle(np.diff(odom[:, 2]))
    return out


def motion_jacobians(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SE(2) motion ``x ⊕ u`` and its Jacobians.

    Parameters
    ----------
    x : ndarray, shape (3,)
        State (x m, y m, θ rad).
    u : ndarray, shape (3,)
        Body-frame increment (dx m, dy m, dθ rad).

    Returns
    -------
    x_next : ndarray, shape (3,)
        ``(x + R(θ)·(dx, dy), θ + dθ)``, θ wrapped.
    F : ndarray, shape (3, 3)
        ∂x_next/∂x.
    G : ndarray, shape (3, 3)
        ∂x_next/∂u (maps body-frame increment noise into the map frame).
    """
    c, s = math.cos(x[2]), math.sin(x[2])
    wx = c * u[0] - s * u[1]
    wy = s * u[0] + c * u[1]
    x_next = np.array([x[0] + wx, x[1] + wy, (x[2] + u[2] + math.pi) % _TWO_PI - math.pi])
    F = np.array([[1.0, 0.0, -wy], [0.0, 1.0, wx], [0.0, 0.0, 1.0]])
    G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return x_next, F, G


def innovation_chi2(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """χ² statistic of a position fix against the current state, computed *before* any update.

    Parameters
    ----------
    x : ndarray, shape (3,)
        State (x m, y m, θ rad).
    P : ndarray, shape (3, 3)
        State covariance.
    z : ndarray, shape (2,)
        Fix position, metres.
    R : ndarray, shape (2, 2)
        Fix covariance, m².

    Returns
    -------
    d2 : float
        Squared Mahalanobis distance ``yᵀS⁻¹y`` (dimensionless; equals filterpy's ``ekf.mahalanobis**2`` after
        ``ekf.update`` from the same state).
    y : ndarray, shape (2,)
        Innovation ``z − Hx``, metres.
    S : ndarray, shape (2, 2)
        Innovation covariance ``HPHᵀ + R``, m².
    """
    y = np.asarray(z, dtype=np.float64) - x[:2]
    S = P[:2, :2] + R
    return _mahalanobis2(S, float(y[0]), float(y[1])), y, S


def _mahalanobis2(S: np.ndarray, y0: float, y1: float) -> float:
    # closed-form 2×2 solve: this runs once per frame, where np.linalg.solve's overhead dominates
    a, b, c = float(S[0, 0]), 0.5 * float(S[0, 1] + S[1, 0]), float(S[1, 1])
    return (c * y0 * y0 - 2.0 * b * y0 * y1 + a * y1 * y1) / (a * c - b * b)


def _hjacobian(x: np.ndarray) -> np.ndarray:
    return _H


def _hx(x: np.ndarray) -> np.ndarray:
    return x[:2]


def _numpy_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filterpy EKF update (Joseph form) written out for H = [I₂ 0]."""
    S = P[:2, :2] + R
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    S_inv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
    K = P[:, :2] @ S_inv  # P Hᵀ S⁻¹
    x_new = x + K @ (z - x[:2])
    I_KH = np.eye(3)
    I_KH[:, :2] -= K
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    return x_new, P_new


def rts_smooth(
    xs: np.ndarray, Ps: np.ndarray, xs_prior: np.ndarray, Ps_prior: np.ndarray, Fs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rauch–Tung–Striebel smoother over stored filter priors (EKF form, angle-wrapped).

    Parameters
    ----------
    xs, Ps : ndarray, shapes (M, 3) and (M, 3, 3)
        Filtered (posterior) states and covariances, frames 0..M-1 of the localized span.
    xs_prior, Ps_prior : ndarray, shapes (M, 3) and (M, 3, 3)
        Predicted states ``x⁻_k`` and covariances ``P⁻_k`` (row 0 unused).
    Fs : ndarray, shape (M, 3, 3)
        Motion Jacobian of the step into frame k, ``F_k`` (row 0 unused).

    Returns
    -------
    xs_smooth, Ps_smooth : ndarray, shapes (M, 3) and (M, 3, 3)
        ``C_k = P_k F_{k+1}ᵀ (P⁻_{k+1})⁻¹``, ``x̂_k = x_k + C_k·wrap(x̂_{k+1} − x⁻_{k+1})``,
        ``P̂_k = P_k + C_k (P̂_{k+1} − P⁻_{k+1}) C_kᵀ``.
    """
    m = len(xs)
    xs_s = np.array(xs, dtype=np.float64, copy=True)
    Ps_s = np.array(Ps, dtype=np.float64, copy=True)
    if m < 2:
        return xs_s, Ps_s
    # every gain depends on forward quantities only, so compute them all at once: C = (P⁻⁻¹ F P)ᵀ
    C = np.linalg.solve(Ps_prior[1:], Fs[1:] @ Ps[:-1]).transpose(0, 2, 1)
    Ct = C.transpose(0, 2, 1)
    x_next = xs_s[-1].copy()
    P_next = Ps_s[-1].copy()
    for k in range(m - 2, -1, -1):
        d = x_next - xs_prior[k + 1]
        d[2] = (d[2] + math.pi) % _TWO_PI - math.pi
        x_k = xs[k] + C[k] @ d
        x_k[2] = (x_k[2] + math.pi) % _TWO_PI - math.pi
        P_k = Ps[k] + C[k] @ (P_next - Ps_prior[k + 1]) @ Ct[k]
        xs_s[k] = x_k
        Ps_s[k] = P_k
        x_next, P_next = x_k, P_k
    return xs_s, Ps_s


def _step_noise(obs: VPRObservations, u: np.ndarray, config: EKFConfig) -> tuple[np.ndarray, str]:
    """Body-frame covariance of each odometry increment, shape (N-1, 3, 3), and where it came from."""
    n_steps = len(u)
    sigma0 = np.asarray(config.odom_sigma0, dtype=np.float64)
    cov = obs.odom_covariance
    mode = config.odom_covariance_mode
    if cov is not None and mode == "auto":
        tr = np.trace(cov, axis1=1, axis2=2)
        mode = "cumulative" if (len(tr) > 1 and tr[-1] > tr[0] and np.all(np.diff(tr) >= -1e-12)) else "ignore"
    if cov is None or mode == "ignore":
        d = np.hypot(u[:, 0], u[:, 1])
        sig = sigma0[None, :] + d[:, None] * np.asarray(config.odom_sigma_per_m)[None, :]
        out = np.zeros((n_steps, 3, 3))
        out[:, [0, 1, 2], [0, 1, 2]] = sig**2
        return out, "model"
    if mode == "per-step":
        step = cov[1:].copy()
    else:
        delta = cov[1:] - cov[:-1]
        delta = 0.5 * (delta + delta.transpose(0, 2, 1))
        w, v = np.linalg.eigh(delta)
        step = (v * np.clip(w, 0.0, None)[:, None, :]) @ v.transpose(0, 2, 1)
        # odometry-frame covariance -> body frame of the step's start pose
        yaw = obs.odom_xyyaw[:-1, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.zeros((n_steps, 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        step = rot.transpose(0, 2, 1) @ step @ rot
    step = step + np.diag(sigma0**2)[None]
    return step, f"covariance:{mode}"


def _resolve_policy(policy: str | EKFPolicy, smooth: bool) -> EKFPolicy:
    if isinstance(policy, EKFPolicy):
        pol = policy
    else:
        name = policy if isinstance(policy, str) else ""
        base = name[: -len(_RTS)] if name.endswith(_RTS) else name
        if base not in EKF_POLICIES:
            raise VprfuseError(f"argument 'policy': unknown EKF policy {policy!r}; available: {available_ekf_policies()}")
        pol = EKF_POLICIES[base]
        smooth = smooth or name.endswith(_RTS)
    if smooth and not pol.smooth:
        pol = dataclasses.replace(pol, name=pol.name + _RTS, smooth=True)
    return pol


def localize_ekf(
    obs: VPRObservations,
    policy: str | EKFPolicy = "ekf-gated",
    smooth: bool = False,
    config: EKFConfig | None = None,
) -> Estimate:
    """Localize a query traverse with the gated EKF, optionally RTS-smoothed.

    Parameters
    ----------
    obs : VPRObservations
        Query odometry, VPR matches and gate verdicts.
    policy : str or EKFPolicy
        A key of :data:`EKF_POLICIES`: ``ekf-ungated``, ``ekf-gated`` (verdict ``"monitor"``), ``ekf-chi2``,
        ``ekf-gated+chi2``, ``ekf-oracle`` (verdict ``"oracle"``), each also with a ``+rts`` suffix.
    smooth : bool
        Run the RTS smoother after the forward pass (implied by a ``+rts`` policy name).
    config : EKFConfig, optional
        Noise, gating and initialisation settings; ``EKFConfig()`` when omitted.

    Returns
    -------
    Estimate
        ``xyyaw`` (N, 3) filtered (causal: frame k uses data up to k only) or smoothed poses; NaN and
        ``localized`` False before the first accepted fix; ``position_sigma_m`` = sqrt of the mean of the x and y
        variances; ``policy`` the canonical name; ``mode`` ``"filter"`` or ``"rts"``. ``info`` holds
        ``init_frame`` (−1 when never initialised), ``n_updates``, ``gates`` (``{gate: {"accepted", "rejected"}}``
        for the verdict gate and ``"chi2"``; the initialising fix is counted under the verdict gate only),
        ``used_fix`` (bool, N: frames whose fix updated the filter, the initialising one included), ``covariance``
        (N, 3, 3: the returned estimate's state covariance, filtered or smoothed; NaN where not localized),
        ``lockout_frames``, ``chi2_threshold``, ``fix_sigma_m``, ``odom_noise``, ``update_backend`` and timings
        ``filter_s``/``smooth_s``.

    Raises
    ------
    VprfuseError
        Unknown policy, a policy whose verdicts are missing from ``obs``, a bad config field, or ``obs`` not a
        :class:`VPRObservations`.
    """
    if not isinstance(obs, VPRObservations):
        raise VprfuseError(f"argument 'obs': expected VPRObservations, got {type(obs).__name__}")
    config = EKFConfig() if config is None else config
    if not isinstance(config, EKFConfig):
        raise VprfuseError(f"argument 'config': expected EKFConfig, got {type(config).__name__}")
    config.validate()
    pol = _resolve_policy(policy, smooth)
    accept = obs.gate(pol.gate)

    t0 = time.perf_counter()
    n = len(obs)
    fix_sigma = config.fix_sigma_m if config.fix_sigma_m is not None else config.fix_sigma_scale * obs.tolerance_m
    R = np.eye(2) * fix_sigma**2
    threshold = config.chi2_threshold
    z_all = obs.match_xyyaw
    u = odometry_increments(obs.odom_xyyaw)
    sigma_u, noise_source = _step_noise(obs, u, config)

    xs = np.full((n, 3), np.nan)
    Ps = np.full((n, 3, 3), np.nan)
    xs_prior = np.full((n, 3), np.nan)
    Ps_prior = np.full((n, 3, 3), np.nan)
    Fs = np.full((n, 3, 3), np.nan)
    used = np.zeros(n, dtype=bool)
    counts = {pol.gate: {"accepted": 0, "rejected": 0}}
    if pol.chi2:
        counts["chi2"] = {"accepted": 0, "rejected": 0}
    lockout_frames: list[int] = []

    accepted_idx = np.flatnonzero(accept)
    k0 = int(accepted_idx[0]) if len(accepted_idx) else -1
    counts[pol.gate]["rejected"] += int(k0 if k0 >= 0 else n)
    ekf = ExtendedKalmanFilter(dim_x=3, dim_z=2) if config.update_backend == "filterpy" else None

    if k0 >= 0:
        x = np.array([z_all[k0, 0], z_all[k0, 1], wrap_angle(float(z_all[k0, 2]))])
        P = np.diag([fix_sigma**2, fix_sigma**2, config.init_heading_sigma_rad**2])
        xs[k0], Ps[k0] = x, P
        used[k0] = True
        counts[pol.gate]["accepted"] += 1
        streak = 0
        for k in range(k0 + 1, n):
            x_pred, F, G = motion_jacobians(x, u[k - 1])
            P_pred = F @ P @ F.T + G @ sigma_u[k - 1] @ G.T
            Fs[k] = F
            x, P = x_pred, P_pred
            take = bool(accept[k])
            z = z_all[k, :2]
            counts[pol.gate]["accepted" if take else "rejected"] += 1
            if take and pol.chi2:
                d2, y, _ = innovation_chi2(x, P, z, R)
                if d2 <= threshold:
                    streak = 0
                elif config.lockout_rejections and streak + 1 >= config.lockout_rejections:
                    # lost, not unlucky: inflate so that the present fix re-anchors the filter
                    P = P.copy()
                    P[:2, :2] += float(y @ y) * np.eye(2)
                    P[2, 2] += config.lockout_heading_sigma_rad**2
                    lockout_frames.append(k)
                    streak = 0
                else:
                    streak += 1
                    take = False
                counts["chi2"]["accepted" if take else "rejected"] += 1
            # the stored prior includes any lockout inflation: it acts as extra process noise at k for the RTS
            xs_prior[k], Ps_prior[k] = x, P
            if take:
                if ekf is not None:
                    ekf.x = x.copy()
                    ekf.P = P.copy()
                    ekf.update(z, HJacobian=_hjacobian, Hx=_hx, R=R)
                    x = np.asarray(ekf.x, dtype=np.float64).reshape(3).copy()
                    P = np.asarray(ekf.P, dtype=np.float64)
                else:
                    x, P = _numpy_update(x, P, z, R)
                x[2] = (x[2] + math.pi) % _TWO_PI - math.pi
                used[k] = True
            xs[k], Ps[k] = x, P
    t_filter = time.perf_counter() - t0

    t_smooth = 0.0
    if pol.smooth and k0 >= 0:
        t1 = time.perf_counter()
        xs[k0:], Ps[k0:] = rts_smooth(xs[k0:], Ps[k0:], xs_prior[k0:], Ps_prior[k0:], Fs[k0:])
        t_smooth = time.perf_counter() - t1

    localized = np.zeros(n, dtype=bool)
    if k0 >= 0:
        localized[k0:] = True
    sigma = np.sqrt(0.5 * (Ps[:, 0, 0] + Ps[:, 1, 1]))
    info: dict[str, Any] = {
        "init_frame": k0,
        "n_updates": int(used.sum()),
        "gates": counts,
        "used_fix": used,
        "covariance": Ps,
        "lockout_frames": lockout_frames,
        "chi2_threshold": threshold if pol.chi2 else None,
        "fix_sigma_m": float(fix_sigma),
        "odom_noise": noise_source,
        "update_backend": config.update_backend,
        "filter_s": t_filter,
        "smooth_s": t_smooth,
        "config": {f.name: getattr(config, f.name) for f in fields(config)},
    }
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=xs,
        localized=localized,
        position_sigma_m=sigma,
        policy=pol.name,
        mode="rts" if pol.smooth else "filter",
        info=info,
    )
