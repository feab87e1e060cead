"""The Kalman-filter back end: an EKF on (x, y, theta) with gated VPR position fixes and an RTS smoother.

Model
-----
* State ``(x m, y m, theta rad)`` in the map frame, covariance ``P`` (3x3).
* Motion: the body-frame odometry increment ``u_k = Pose2(odom[k-1]).between(Pose2(odom[k]))`` composed onto the
  state (SE(2) ``x (+) u``). x and P are propagated here with the motion Jacobians, because filterpy's ``predict``
  assumes a linear ``F x + B u`` model.
* Process noise per step: the shared odometry model (:func:`vprfuse.fusion.core.noise.step_covariance`), the same
  input the factor graph gets.
* VPR fix: ``z = obs.match_xyyaw[k, :2]`` (the matched reference position), ``R = sigma_fix^2 I``; applied with
  filterpy's ``ExtendedKalmanFilter.update``; theta is wrapped afterwards.
* Gates: a verdict gate (``"monitor"`` etc.) and/or a chi-square innovation test computed *before* the update
  (``d^2 = y^T S^-1 y``, ``y = z - Hx``, ``S = HPH^T + R``; filterpy computes ``mahalanobis`` inside ``update``,
  too late).
* Initialisation at the first fix the verdict gate accepts (the chi-square gate cannot test before there is a
  state): position from the fix, heading from the matched reference pose's yaw, ``P = diag(sigma_fix^2,
  sigma_fix^2, sigma_theta0^2)``. Earlier frames are not localized. A lockout guard re-anchors a filter whose
  chi-square gate has rejected many fixes in a row (see :class:`~vprfuse.fusion.core.config.EKFConfig`), which also
  undoes an initialisation on an outlier.
* Smoothing: an RTS smoother over stored priors (filterpy's smoothers ignore control inputs and have no EKF
  variant) over the localized span; it never extends the estimate before the first fix.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from vprfuse.fusion.core import se2
from vprfuse.fusion.core.config import EKFConfig, LocalizerConfig
from vprfuse.fusion.core.noise import step_covariance
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy

__all__ = ["innovation_chi2", "localize_ekf", "motion_jacobians", "rts_smooth"]

_H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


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
    x_next = np.array([x[0] + wx, x[1] + wy, se2.wrap_angle(x[2] + u[2])])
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
        d[2] = se2.wrap_angle(d[2])
        x_k = xs[k] + C[k] @ d
        x_k[2] = se2.wrap_angle(x_k[2])
        P_k = Ps[k] + C[k] @ (P_next - Ps_prior[k + 1]) @ Ct[k]
        xs_s[k] = x_k
        Ps_s[k] = P_k
        x_next, P_next = x_k, P_k
    return xs_s, Ps_s


@dataclass
class _Pass:
    """What the forward pass stores per frame (NaN where not localized) for the smoother and the diagnostics."""

    xs: np.ndarray
    Ps: np.ndarray
    xs_prior: np.ndarray
    Ps_prior: np.ndarray
    Fs: np.ndarray
    used: np.ndarray
    counts: dict[str, dict[str, int]]
    k0: int = -1
    lockout_frames: list[int] = field(default_factory=list)

    @classmethod
    def empty(cls, n: int, policy: Policy) -> _Pass:
        counts = {policy.verdict_key: {"accepted": 0, "rejected": 0}}
        if policy.chi2:
            counts["chi2"] = {"accepted": 0, "rejected": 0}
        nan3, nan33 = np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan)
        return cls(nan3, nan33, nan3.copy(), nan33.copy(), nan33.copy(), np.zeros(n, dtype=bool), counts)


def _forward(
    obs: VPRObservations, policy: Policy, accept: np.ndarray, q: np.ndarray, fix_sigma: float, cfg: EKFConfig
) -> _Pass:
    """The filter from the first accepted fix on, with the verdict gate, the chi-square gate and the lockout guard."""
    n = len(obs)
    out = _Pass.empty(n, policy)
    gate = out.counts[policy.verdict_key]
    R = np.eye(2) * fix_sigma**2
    threshold = cfg.chi2_threshold
    z_all = obs.match_xyyaw
    u = se2.increments(obs.odom_xyyaw)
    accepted_idx = np.flatnonzero(accept)
    k0 = int(accepted_idx[0]) if len(accepted_idx) else -1
    gate["rejected"] += int(k0 if k0 >= 0 else n)
    if k0 < 0:
        return out
    ekf = ExtendedKalmanFilter(dim_x=3, dim_z=2) if cfg.update_backend == "filterpy" else None
    x = np.array([z_all[k0, 0], z_all[k0, 1], se2.wrap_angle(float(z_all[k0, 2]))])
    P = np.diag([fix_sigma**2, fix_sigma**2, cfg.init_heading_sigma_rad**2])
    out.k0 = k0
    out.xs[k0], out.Ps[k0] = x, P
    out.used[k0] = True
    gate["accepted"] += 1
    streak = 0
    for k in range(k0 + 1, n):
        x, F, G = motion_jacobians(x, u[k - 1])
        P = F @ P @ F.T + G @ q[k] @ G.T
        out.Fs[k] = F
        take = bool(accept[k])
        z = z_all[k, :2]
        gate["accepted" if take else "rejected"] += 1
        if take and policy.chi2:
            d2, y, _ = innovation_chi2(x, P, z, R)
            if d2 <= threshold:
                streak = 0
            elif cfg.lockout_rejections and streak + 1 >= cfg.lockout_rejections:
                # lost, not unlucky: inflate so that the present fix re-anchors the filter
                P = P.copy()
                P[:2, :2] += float(y @ y) * np.eye(2)
                P[2, 2] += cfg.lockout_heading_sigma_rad**2
                out.lockout_frames.append(k)
                streak = 0
            else:
                streak += 1
                take = False
            out.counts["chi2"]["accepted" if take else "rejected"] += 1
        # the stored prior includes any lockout inflation: it acts as extra process noise at k for the RTS
        out.xs_prior[k], out.Ps_prior[k] = x, P
        if take:
            if ekf is not None:
                ekf.x = x.copy()
                ekf.P = P.copy()
                ekf.update(z, HJacobian=_hjacobian, Hx=_hx, R=R)
                x = np.asarray(ekf.x, dtype=np.float64).reshape(3).copy()
                P = np.asarray(ekf.P, dtype=np.float64)
            else:
                x, P = _numpy_update(x, P, z, R)
            x[2] = se2.wrap_angle(x[2])
            out.used[k] = True
        out.xs[k], out.Ps[k] = x, P
    return out


def localize_ekf(obs: VPRObservations, policy: Policy, config: LocalizerConfig = LocalizerConfig()) -> Estimate:
    """Localize a query traverse with the gated EKF under a policy whose ``backend`` is ``"ekf"``.

    Parameters
    ----------
    obs : VPRObservations
        Query odometry, VPR matches and gate verdicts.
    policy : Policy
        Its ``gate`` (``None`` accepts every fix), ``chi2`` (add the innovation gate) and ``rts`` (smooth).
    config : LocalizerConfig
        The shared odometry noise and fix sigma, and the filter's own settings (``config.ekf``).

    Returns
    -------
    Estimate
        ``xyyaw`` (N, 3) filtered (causal: frame k uses data up to k only) or RTS-smoothed poses; NaN and
        ``localized`` False before the first accepted fix; ``position_sigma_m`` = sqrt of the mean of the x and y
        variances; ``mode`` ``"causal"`` or ``"smooth"``. ``info`` holds ``init_frame`` (-1 when never
        initialised), ``n_updates``, ``gates`` (``{gate: {"accepted", "rejected"}}`` for the verdict gate and
        ``"chi2"``; the initialising fix is counted under the verdict gate only), ``used_fix`` (bool, N: frames
        whose fix updated the filter, the initialising one included), ``covariance`` (N, 3, 3: the returned
        estimate's state covariance; NaN where not localized), ``lockout_frames``, ``chi2_threshold``,
        ``fix_sigma_m``, ``odom_noise``, ``update_backend`` and timings ``filter_s``/``smooth_s``.
    """
    cfg = config.ekf
    config.validate()
    accept = obs.gate(policy.verdict_key)
    t0 = time.perf_counter()
    fix_sigma = config.fix_sigma(obs)
    q, noise_source = step_covariance(obs.odom_xyyaw, obs.odom_covariance, config.odometry)
    fp = _forward(obs, policy, accept, q, fix_sigma, cfg)
    t_filter = time.perf_counter() - t0
    xs, Ps, k0 = fp.xs, fp.Ps, fp.k0
    t_smooth = 0.0
    if policy.rts and k0 >= 0:
        t1 = time.perf_counter()
        xs[k0:], Ps[k0:] = rts_smooth(xs[k0:], Ps[k0:], fp.xs_prior[k0:], fp.Ps_prior[k0:], fp.Fs[k0:])
        t_smooth = time.perf_counter() - t1
    localized = np.zeros(len(obs), dtype=bool)
    if k0 >= 0:
        localized[k0:] = True
    info: dict[str, Any] = {
        "init_frame": k0,
        "n_updates": int(fp.used.sum()),
        "gates": fp.counts,
        "used_fix": fp.used,
        "covariance": Ps,
        "lockout_frames": fp.lockout_frames,
        "chi2_threshold": cfg.chi2_threshold if policy.chi2 else None,
        "fix_sigma_m": float(fix_sigma),
        "odom_noise": noise_source,
        "update_backend": cfg.update_backend,
        "filter_s": t_filter,
        "smooth_s": t_smooth,
        "config": {f.name: getattr(cfg, f.name) for f in fields(cfg)},
    }
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=xs,
        localized=localized,
        position_sigma_m=np.sqrt(0.5 * (Ps[:, 0, 0] + Ps[:, 1, 1])),
        policy=policy.name,
        mode="smooth" if policy.rts else "causal",
        info=info,
    )
