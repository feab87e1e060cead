"""Causal mode of the graph back end: the estimate at frame k uses data up to k only.

Between accepted fixes the causal MAP of the newest pose is the last optimised pose composed with odometry, so the
optimiser runs only when a fix arrives: the smoother holds one keyframe per accepted fix, joined by the odometry
composed between them (mean by composition, covariance by first-order propagation,
:func:`~vprfuse.fusion.core.noise.relative_covariance`), in a GTSAM ``IncrementalFixedLagSmoother`` whose lag
(``causal_lag_s``) bounds the cost; ``causal_update_interval_s`` batches the fixes that arrive within it into one
update. Every other frame is the newest optimised keyframe's estimate *as it was then* composed with odometry
(vectorised). With a finite lag the old keyframes are marginalised at their linearisation point, and iSAM2 takes one
Gauss-Newton step per update, so the causal estimate approximates the full-information causal MAP.

Policies with ``chi2`` (the gated Gaussian ones) test each gated fix at arrival against the odometry prediction:
the squared innovation over (fix variance + the newest run's marginal position variance + the odometry's since) must
lie within ``GraphConfig.chi2_threshold``; a rejected fix's keyframe stays, without its fix. A test against the estimate
holds only where the estimate is confirmed: a fix is rejected only once ``chi2_min_agreeing`` of the last
``chi2_window`` gated fixes passed and while no more than half of them failed (otherwise the estimate rather than the
fixes may be wrong, and failing fixes are used untested).

``soft`` policies compute each fix's inlier responsibility once, at arrival, from the innovation against the
odometry prediction (no later revision: that would not be causal).

A failed smoother update (GTSAM's ``IndeterminantLinearSystemException``: it strikes when the smoother has lost
track, its marginal sigma grown to hundreds of metres against centimetre odometry steps; docs/libraries.md §7) is
recovered where it happens: the smoother is rebuilt from a prior on the last optimised keyframe (its marginal
inflated where that is tight, else a weak default) and the pending factors are added again; if that fails too, the
pending fixes are dropped (odometry kept). Each step goes to ``info["solver_events"]`` with a one-line warning;
:class:`~vprfuse.errors.SolverError` when nothing works.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, X

from vprfuse.errors import SolverError
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.config import GraphConfig
from vprfuse.fusion.core.factors import (
    SOLVER_EXCEPTIONS,
    anchor_factor,
    covariance_model,
    fix_factor,
    position_sigma,
    record_solver_event,
)
from vprfuse.fusion.core.noise import relative_covariance
from vprfuse.fusion.core.odometry_bias import (
    bias_factor,
    bias_walk_factor,
    corrected_odometry,
    corrected_relative,
    corrected_relative_jacobian,
)
from vprfuse.fusion.core.problem import GraphProblem, responsibility

__all__ = ["solve_causal"]


@dataclass(frozen=True)
class _Seed:
    """The last optimised keyframe: frame, time (s), pose (3,), its marginal (3, 3) or None, and where the odometry
    bias is estimated its value (2,) and the prior sigmas (2,) it restarts with."""

    frame: int
    time_s: float
    pose: np.ndarray
    cov: np.ndarray | None
    bias: np.ndarray | None = None
    bias_sigma: tuple[float, float] | None = None


class _Smoother:
    """``IncrementalFixedLagSmoother`` plus the recovery of the module docstring."""

    def __init__(self, cfg: GraphConfig, fallback_sigmas: tuple[float, float, float], events: list[dict[str, Any]]):
        self.cfg = cfg
        self.fallback = np.diag(np.square(fallback_sigmas))
        self.events = events
        self.dropped: list[int] = []
        self.smoother = self._new()

    def _new(self) -> gtsam.IncrementalFixedLagSmoother:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        params.relinearizeSkip = self.cfg.relinearize_skip
        params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(self.cfg.wildfire_threshold))
        return gtsam.IncrementalFixedLagSmoother(self.cfg.causal_lag_s, params)

    def update(
        self,
        factors: list[tuple[int | None, Any]],
        v: gtsam.Values,
        stamps: list[tuple[int, float]],
        last: _Seed | None,
    ) -> None:
        """Add ``factors`` (frame of a fix or None, factor), new ``v`` and ``stamps``; ``last`` is the last optimised
        keyframe, the seed of a rebuilt smoother."""

        def attempt(smoother, keep_fixes: bool, seed: bool) -> None:
            g = gtsam.NonlinearFactorGraph()
            vals = gtsam.Values(v)
            st = gtsam.FixedLagSmootherKeyTimestampMap()
            for key, t in stamps:
                st.insert((key, t))
            if seed and last is not None:
                frame, t_last, pose, cov = last.frame, last.time_s, last.pose, last.cov
                # A weak regularising prior: the last marginal inflated (2x sigma) where it is tighter than the
                # default, else the default. A lost smoother's marginal (sigma of hundreds of metres against
                # centimetre odometry steps) is what makes iSAM2's system indeterminate in the first place.
                tight = cov is not None and np.all(np.linalg.eigvalsh(4.0 * cov) <= np.diag(self.fallback).min())
                c = 4.0 * cov + 1e-9 * np.eye(3) if cov is not None and tight else self.fallback
                g.add(gtsam.PriorFactorPose2(X(frame), gtsam.Pose2(*pose), gtsam.noiseModel.Gaussian.Covariance(c)))
                vals.insert(X(frame), gtsam.Pose2(*pose))
                st.insert((X(frame), t_last))
                if last.bias is not None:  # the odometry bias restarts at its estimate, with its prior's width
                    model = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(last.bias_sigma, dtype=np.float64))
                    g.add(gtsam.PriorFactorPoint2(B(frame), last.bias, model))
                    vals.insert(B(frame), last.bias)
                    st.insert((B(frame), t_last))
            for fix_frame, f in factors:
                if keep_fixes or fix_frame is None:
                    g.add(f)
            smoother.update(g, vals, st)

        try:
            attempt(self.smoother, True, False)
            return
        except SOLVER_EXCEPTIONS as exc:
            what = "rebuilt the smoother from a prior on the last keyframe" if last else "retried"
            record_solver_event(self.events, "fixed-lag smoother update", what, exc)
        for keep in (True, False):
            self.smoother = self._new()
            try:
                attempt(self.smoother, keep, True)
                if not keep:
                    self.dropped += [f for f, _ in factors if f is not None]
                return
            except SOLVER_EXCEPTIONS as exc:
                if keep:
                    action = "dropped this update's VPR fixes"
                    record_solver_event(self.events, "rebuilt smoother update", action, exc)
                else:
                    record_solver_event(self.events, "rebuilt smoother update without fixes", "giving up", exc)
        raise SolverError(
            f"graph: the causal smoother failed even without this update's fixes ({self.events[-1]['error']})"
        )


def solve_causal(
    pb: GraphProblem, kernel: str | None, want_sigma: bool
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Causal estimates of frames f0.. (N, 3) and their position sigma (N,), NaN before f0; and diagnostics."""
    obs, cfg = pb.obs, pb.config.graph
    odom, n = obs.odom_xyyaw, len(obs)
    kf = pb.fix_frames
    match = obs.match_xyyaw
    mixture = pb.policy.weighting == "mixture"
    chi2 = pb.policy.chi2  # the innovation test on gated fixes
    chi2_bound = cfg.chi2_threshold
    pred_var = pb.sigma_m**2  # position variance per axis of the newest run's estimate, m^2
    recent: deque[bool] = deque(maxlen=cfg.chi2_window)  # of the newest gated fixes, which failed the test
    rejected: list[int] = []
    suspended = 0  # gated fixes used untested while the test had broken down
    prob = obs.probability if obs.probability is not None else np.ones(n)
    rel = se2.between(odom[kf[:-1]], odom[kf[1:]])
    rel_cov = relative_covariance(odom, pb.cum, kf[:-1], kf[1:])

    bias_on = pb.estimates_bias
    noise = pb.config.odometry
    # where the bias is estimated: the steps (step k: frame k to k + 1) and the odometer, a property computed from
    # the whole odometry, each once
    steps = se2.between(odom[:-1], odom[1:]) if bias_on else None
    odometer = obs.odometer_m if bias_on else None
    bias = np.zeros(2)  # the newest estimate of the odometry bias (scale, heading rate), where it is estimated
    upd_bias: list[np.ndarray] = []
    upd_bias_cov: list[np.ndarray] = []
    keyframe_bias = np.zeros((len(kf), 2))  # each keyframe's bias as last estimated while it was in the window
    keyframe_at = {int(c): m for m, c in enumerate(kf)}
    pending: list[int] = []

    events: list[dict[str, Any]] = []
    fallback = (3.0 * pb.sigma_m, 3.0 * pb.sigma_m, cfg.heading_prior_sigma_rad)
    smoother = _Smoother(cfg, fallback, events)

    times = obs.times_s
    rel_pose = [gtsam.Pose2(*r) for r in rel]
    rel_var = 0.5 * (rel_cov[:, 0, 0] + rel_cov[:, 1, 1])
    s_out2 = cfg.mixture_outlier_sigma_m**2
    upd_m: list[int] = []  # keyframe (position in kf) of each optimiser run
    upd_est: list[tuple[float, float, float]] = []
    upd_cov: list[np.ndarray] = []
    weights = np.ones(len(kf))
    latency = np.zeros(len(kf))
    factors: list[tuple[int | None, Any]] = []
    v, stamps = gtsam.Values(), []
    seed_kf: _Seed | None = None
    last_run_s = -np.inf
    prev = gtsam.Pose2(*match[kf[0]])
    t0 = time.perf_counter()
    for m, c in enumerate(kf.tolist()):
        t_kf = time.perf_counter()
        sig = float(pb.fix_sigma[c])
        use_fix = True  # False where the chi-square test rejects this keyframe's fix
        if m == 0:
            pred = prev
            factors.append((None, anchor_factor(c, match[c], cfg)))
            if bias_on:
                prior = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(noise.bias_sigma, dtype=np.float64))
                factors.append((None, gtsam.PriorFactorPoint2(B(c), np.zeros(2), prior)))
        else:
            a = int(kf[m - 1])
            if bias_on:
                assert steps is not None and odometer is not None  # made where the bias is estimated
                pred = prev.compose(gtsam.Pose2(*corrected_relative(steps[a:c], bias)[-1]))
                factors.append((None, bias_factor(a, c, steps[a:c], covariance_model(rel_cov[m - 1]))))
                factors.append((None, bias_walk_factor(a, c, odometer[c] - odometer[a], noise.bias_walk)))
            else:
                pred = prev.compose(rel_pose[m - 1])
                between = gtsam.BetweenFactorPose2(X(a), X(c), rel_pose[m - 1], covariance_model(rel_cov[m - 1]))
                factors.append((None, between))
            pred_var += float(rel_var[m - 1])
            r2 = (match[c, 0] - pred.x()) ** 2 + (match[c, 1] - pred.y()) ** 2  # squared innovation, m^2
            if chi2:
                fails = bool(r2 / (sig**2 + pred_var) > chi2_bound)
                failed = sum(recent)
                if fails and (len(recent) - failed < cfg.chi2_min_agreeing or 2 * failed > cfg.chi2_window):
                    # the estimate is not yet confirmed, or most recent fixes disagree with it: it may be what is wrong
                    suspended += 1
                elif fails:
                    rejected.append(c)
                    use_fix = False
                recent.append(fails)
            if mixture:
                # E-step at arrival: innovation against the odometry prediction (the newest odometry only).
                w = float(responsibility(np.array(r2), prob[c], pb.sigma_m**2 + rel_var[m - 1], s_out2))
                weights[m] = w
                sig = pb.sigma_m / np.sqrt(max(w, 1e-8))
        if use_fix:
            factors.append((c, fix_factor(c, match[c], sig, kernel, cfg)))
        v.insert(X(c), pred)
        stamps.append((X(c), float(times[c])))
        if bias_on:
            v.insert(B(c), bias)
            stamps.append((B(c), float(times[c])))
            pending.append(m)
        if times[c] - last_run_s >= cfg.causal_update_interval_s or m == len(kf) - 1:
            smoother.update(factors, v, stamps, seed_kf)
            prev = smoother.smoother.calculateEstimatePose2(X(c))
            upd_m.append(m)
            upd_est.append((prev.x(), prev.y(), prev.theta()))
            cov = None
            if want_sigma or chi2:
                marginal = np.asarray(smoother.smoother.marginalCovariance(X(c)))
                pred_var = 0.5 * float(marginal[0, 0] + marginal[1, 1])
                cov = marginal
                if want_sigma:
                    upd_cov.append(marginal)
            if bias_on:
                window = smoother.smoother.calculateEstimate()
                for k in pending:  # one already past the lag keeps the value it was added with
                    keyframe_bias[k] = bias
                pending = []
                for key in window.keys():  # every bias still in the window, as revised by this update
                    sym = gtsam.Symbol(key)
                    if sym.chr() == ord("b"):
                        keyframe_bias[keyframe_at[int(sym.index())]] = window.atPoint2(key)
                bias = keyframe_bias[m].copy()
                upd_bias.append(bias)
                if want_sigma:
                    upd_bias_cov.append(smoother.smoother.marginalCovariance(B(c)))
            seed_kf = _Seed(c, float(times[c]), np.array(upd_est[-1]), cov, bias if bias_on else None, noise.bias_sigma)
            factors, v, stamps = [], gtsam.Values(), []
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
    # where the bias is estimated, each run's frames follow the odometry corrected by that run's estimate
    run_odom = corrected_odometry(odom, run_frames, np.asarray(upd_bias), pb.f0) if bias_on else odom
    t_ak = se2.between(run_odom[a], run_odom[frames])
    xyyaw[pb.f0 :] = se2.compose(np.asarray(upd_est)[last], t_ak)
    if want_sigma:
        cov_run = np.asarray(upd_cov)[last]
        cov = se2.transform_covariance(se2.adjoint(se2.inverse(t_ak)), cov_run) + relative_covariance(
            odom, pb.cum, a, frames
        )
        if bias_on:
            assert steps is not None
            cov[:, :2, :2] += _bias_covariance(steps, run_frames, last, t_ak, upd_bias, upd_bias_cov)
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
    if events:
        info["solver_events"] = events
    if smoother.dropped:
        info["dropped_fixes"] = smoother.dropped
    if mixture:
        info["mean_inlier_weight"] = float(weights.mean())
    if chi2:
        info["chi2_rejected"] = len(rejected)
        info["chi2_rejected_frames"] = np.asarray(rejected, dtype=np.int64)
        info["chi2_suspended"] = suspended
    if bias_on:
        info["odometry_bias"] = {"scale": float(bias[0]), "heading_rate_rad_per_m": float(bias[1])}
        info["keyframe_bias"] = keyframe_bias
    return xyyaw, sigma, info


def _bias_covariance(
    steps: np.ndarray,
    run_frames: np.ndarray,
    last: np.ndarray,
    t_ak: np.ndarray,
    bias: list[np.ndarray],
    bias_cov: list[np.ndarray],
) -> np.ndarray:
    """The position covariance (F, 2, 2) that the uncertainty of the bias of the newest run at or before each frame
    adds to the frame's pose, in the frame's own frame (first order; its correlation with the run's pose is left
    out); ``t_ak`` (F, 3): each frame's pose relative to that run."""
    cov = np.zeros((len(last), 2, 2))
    runs, first = np.unique(last, return_index=True)  # ``last`` ascends: each run's frames are one block
    ends = np.append(first[1:], len(last))
    for r, i0, i1 in zip(runs, first, ends, strict=True):
        a = int(run_frames[r])  # the block is frames a .. a + (i1 - i0) - 1
        if i1 - i0 < 2:
            continue
        j = corrected_relative_jacobian(steps[a : a + i1 - i0 - 1], bias[r])  # in the run's frame
        c, sn = np.cos(t_ak[i0 + 1 : i1, 2]), np.sin(t_ak[i0 + 1 : i1, 2])
        rot_t = np.stack([np.stack([c, sn], -1), np.stack([-sn, c], -1)], -2)  # R(theta)^T, into the frame's
        jk = rot_t @ j
        cov[i0 + 1 : i1] = jk @ bias_cov[r] @ np.swapaxes(jk, 1, 2)
    return cov
