"""Causal mode of the graph back end: the estimate at frame k uses data up to k only.

Between accepted fixes the causal MAP of the newest pose is the last optimised pose composed with odometry, so the
optimiser runs only when a fix arrives: the smoother holds one keyframe per accepted fix, joined by the odometry
composed between them (mean by composition, covariance by first-order propagation,
:func:`~vprfuse.fusion.core.noise.relative_covariance`), in a GTSAM ``IncrementalFixedLagSmoother`` whose lag
(``causal_lag_s``) bounds the cost; ``causal_update_interval_s`` batches the fixes that arrive within it into one
update. Every other frame is the newest optimised keyframe's estimate *as it was then* composed with odometry
(vectorised). With a finite lag the old keyframes are marginalised at their linearisation point, and iSAM2 takes one
Gauss-Newton step per update, so the causal estimate approximates the full-information causal MAP.

``soft`` policies compute each fix's inlier responsibility once, at arrival, from the innovation against the
odometry prediction (no later revision: that would not be causal).
"""

from __future__ import annotations

import time
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from vprfuse.fusion.core import se2
from vprfuse.fusion.core.factors import anchor_factor, covariance_model, fix_factor, position_sigma
from vprfuse.fusion.core.noise import relative_covariance
from vprfuse.fusion.core.problem import GraphProblem, responsibility

__all__ = ["solve_causal"]


def solve_causal(
    pb: GraphProblem, kernel: str | None, want_sigma: bool
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Causal estimates of frames f0.. (N, 3) and their position sigma (N,), NaN before f0; and diagnostics."""
    obs, cfg = pb.obs, pb.config.graph
    odom, n = obs.odom_xyyaw, len(obs)
    kf = pb.fix_frames
    match = obs.match_xyyaw
    mixture = pb.policy.weighting == "mixture"
    prob = obs.probability if obs.probability is not None else np.ones(n)
    rel = se2.between(odom[kf[:-1]], odom[kf[1:]])
    rel_cov = relative_covariance(odom, pb.cum, kf[:-1], kf[1:])

    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(cfg.relinearize_threshold)
    params.relinearizeSkip = cfg.relinearize_skip
    params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(cfg.wildfire_threshold))
    smoother = gtsam.IncrementalFixedLagSmoother(cfg.causal_lag_s, params)

    times = obs.times_s
    rel_pose = [gtsam.Pose2(*r) for r in rel]
    rel_var = 0.5 * (rel_cov[:, 0, 0] + rel_cov[:, 1, 1])
    s_out2 = cfg.mixture_outlier_sigma_m**2
    upd_m: list[int] = []  # keyframe (position in kf) of each optimiser run
    upd_est: list[tuple[float, float, float]] = []
    upd_cov: list[np.ndarray] = []
    weights = np.ones(len(kf))
    latency = np.zeros(len(kf))
    g, v, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.FixedLagSmootherKeyTimestampMap()
    last_run_s = -np.inf
    prev = gtsam.Pose2(*match[kf[0]])
    t0 = time.perf_counter()
    for m, c in enumerate(kf.tolist()):
        t_kf = time.perf_counter()
        sig = float(pb.fix_sigma[c])
        if m == 0:
            pred = prev
            g.add(anchor_factor(c, match[c], cfg))
        else:
            pred = prev.compose(rel_pose[m - 1])
            g.add(gtsam.BetweenFactorPose2(X(int(kf[m - 1])), X(c), rel_pose[m - 1], covariance_model(rel_cov[m - 1])))
            if mixture:
                # E-step at arrival: innovation against the odometry prediction (the newest odometry only).
                r2 = (match[c, 0] - pred.x()) ** 2 + (match[c, 1] - pred.y()) ** 2
                w = float(responsibility(np.array(r2), prob[c], pb.sigma_m**2 + rel_var[m - 1], s_out2))
                weights[m] = w
                sig = pb.sigma_m / np.sqrt(max(w, 1e-8))
        g.add(fix_factor(c, match[c], sig, kernel, cfg))
        v.insert(X(c), pred)
        stamps.insert((X(c), float(times[c])))
        if times[c] - last_run_s >= cfg.causal_update_interval_s or m == len(kf) - 1:
            smoother.update(g, v, stamps)
            prev = smoother.calculateEstimatePose2(X(c))
            upd_m.append(m)
            upd_est.append((prev.x(), prev.y(), prev.theta()))
            if want_sigma:
                upd_cov.append(smoother.marginalCovariance(X(c)))
            g, v, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.FixedLagSmootherKeyTimestampMap()
            last_run_s = float(times[c])
        else:
            prev = pred  # buffered: optimised at the next run
        latency[m] = time.perf_counter() - t_kf
    solve_s = time.perf_counter() - t0
    t0 = time.perf_counter()

    # Every frame: the newest optimised keyframe at or before it, as it was then, composed with odometry.
    xyyaw = np.full((n, 3), np.nan)
    sigma = np.full(n, np.nan)
    frames = np.arange(pb.f0, n)
    run_frames = kf[np.asarray(upd_m)]
    last = np.searchsorted(run_frames, frames, side="right") - 1
    a = run_frames[last]
    t_ak = se2.between(odom[a], odom[frames])
    xyyaw[pb.f0 :] = se2.compose(np.asarray(upd_est)[last], t_ak)
    if want_sigma:
        cov_run = np.asarray(upd_cov)[last]
        cov = se2.transform_covariance(se2.adjoint(se2.inverse(t_ak)), cov_run) + relative_covariance(
            odom, pb.cum, a, frames
        )
        sigma[pb.f0 :] = position_sigma(cov)
    # Per-frame latency, s: a keyframe's update; other frames' share of the vectorised composition.
    frame_latency = np.full(n - pb.f0, (time.perf_counter() - t0) / max(n - pb.f0, 1))
    frame_latency[kf - pb.f0] += latency
    info = {
        "n_keyframes": len(kf),
        "n_updates": len(upd_m),
        "causal_solve_s": solve_s,
        "frame_latency_s": frame_latency,
    }
    if mixture:
        info["mean_inlier_weight"] = float(weights.mean())
    return xyyaw, sigma, info
