"""The gated factor-graph localizer: wheel odometry plus VPR fixes in GTSAM, with pluggable gating policies.

Graph (one ``Pose2`` ``X(i)`` per query frame, from the first accepted fix on):

* ``BetweenFactorPose2`` between consecutive wheel-odometry poses, ``Pose2(odom[i-1]).between(Pose2(odom[i]))``,
  with per-step sigmas ``odom_sigma0 + odom_sigma_per_m * step_length`` (x m, y m, yaw rad), or the bag's
  ``obs.odom_covariance[i]`` read as the covariance of the step from frame i-1 to i;
* one VPR fix per used frame at the matched reference pose ``obs.match_xyyaw``: ``PoseTranslationPrior2D``
  (position only, default) or ``PriorFactorPose2``, sigma ``fix_sigma_m`` (default ``obs.tolerance_m``);
* a weak ``PriorFactorPose2`` on the anchor frame (the first accepted fix) at the matched reference pose, whose
  yaw gives the initial heading (``heading_prior_sigma_rad``, default 0.5 rad, position sigma 100 m): it only fixes
  the heading gauge until two fixes constrain it, and assumes the query drives the route in the reference's
  direction.

Frames before the anchor are not localized (``localized`` False, NaN pose).

Modes:

* ``smooth``: batch Levenberg–Marquardt over the whole log with METIS ordering (COLAMD overflows the stack near 100k
  poses, library-facts §2.4). Logs longer than ``warm_start_min_frames`` start from the causal (forward) solution
  instead of dead reckoning, which on long logs lies outside the basin of the right minimum (§2.4); that causal
  pass uses a Cauchy kernel on the fixes whatever the policy, so false accepts do not spoil the start.
* ``causal``: the estimate at frame k uses data up to k only. Between accepted fixes the causal MAP of the newest
  pose is the last optimised pose composed with odometry, so the optimiser runs only when a fix arrives: the
  smoother holds one keyframe per accepted fix, joined by the odometry composed between them (mean by composition,
  covariance by first-order propagation, :func:`relative_covariance`), in a GTSAM ``IncrementalFixedLagSmoother``
  whose lag (``causal_lag_s``) bounds the cost; ``causal_update_interval_s`` (default 0.2 s) batches the fixes
  that arrive within it into one update. Every other frame is the newest optimised keyframe's estimate *as it was
  then* composed with odometry (vectorised). With a finite lag the old keyframes are marginalised at their
  linearisation point, and iSAM2 takes one Gauss–Newton step per update, so the causal estimate is an
  approximation of the full-information causal MAP (centimetres on the test route).

Policies (:mod:`vprfuse.fusion.core.policies`): ``ungated``, ``gated``, ``soft``, ``robust:<kernel>``, ``gnc``, ``gated+cauchy``,
``gated+gnc``, ``svm``, ``np``, ``nr``, ``oracle``, ``hoq`` (and ``hoq:<gate>``).

``soft`` — how the monitor's probability p shapes a fix. Two forms are implemented and compared in
``benchmarks/bench_graph.py`` and ``tests/test_graph.py``:

* ``soft:inflate``: sigma / p. Simple, but an aliasing outlier with p = 0.05 still pulls with sigma = 20 x 0.5 m,
  and many such fixes add up to a bias;
* ``soft:mixture`` (= ``soft``): each fix is the mixture p N(0, sigma^2) + (1 - p) N(0, sigma_out^2), solved by EM
  (generalised EM: each M-step is a warm-started LM solve with sigma / sqrt(w), w the posterior inlier
  responsibility). The prior p is the monitor's, the data decide how far to trust it, and an outlier far from the
  odometry gets w ~ 0 (it drops out) however many there are. It measured better than inflation on the synthetic
  route (see the benchmark table), so it is the default. In causal mode the responsibility is computed once, at
  arrival, from the innovation against the odometry prediction (no later revision: that would not be causal).

Sigma: ``position_sigma`` is sqrt of the mean of the x and y marginal variances, metres. ``smooth`` uses
``gtsam.Marginals``; computing every frame costs about 0.5 ms a frame, so the default ``"sampled"`` evaluates
``sigma_samples`` evenly spaced frames plus every frame when the log is shorter, and interpolates linearly between
them (it can miss the dip at a fix); ``"full"`` evaluates every frame; ``"none"`` skips it. ``causal`` reads the
smoother's marginal at each keyframe and propagates it with the odometry covariance to the frames in between.

HoQ as a graph — see :func:`hoq_along_track` (1-D, identical to :func:`vprfuse.fusion.core.hoq.hoq_reference`) and the ``hoq``
policy (2-D).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal, TypeVar

import gtsam
import numpy as np
from gtsam.symbol_shorthand import S, X

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import DEFAULT_KERNEL_PARAMS, POLICIES, REDESCENDING, Policy, available_policies, get_policy

__all__ = [
    "POLICIES",
    "GraphConfig",
    "available_policies",
    "compose",
    "between",
    "hoq_along_track",
    "hoq_best_fix",
    "hoq_subgraph",
    "localize",
    "odometry_step_covariance",
    "relative_covariance",
]

T = TypeVar("T")


@dataclass(frozen=True)
class GraphConfig:
    """Tuning of :func:`localize`. Units: metres, radians, seconds.

    Parameters
    ----------
    odom_sigma0 : tuple of 3 float
        Per-step odometry sigma floor (x m, y m, yaw rad), in the robot frame.
    odom_sigma_per_m : tuple of 3 float
        Added per metre of the step's length (m/m, m/m, rad/m).
    use_odom_covariance : bool
        Use ``obs.odom_covariance`` (per-step covariance, frame i-1 to i) when present.
    fix_factor : {"position", "pose"}
        ``PoseTranslationPrior2D`` (default) or ``PriorFactorPose2`` with ``fix_yaw_sigma_rad``.
    fix_sigma_m : float or None
        VPR fix sigma, metres; ``None`` uses ``fix_sigma_scale * obs.tolerance_m``.
    heading_prior_sigma_rad, anchor_position_sigma_m : float
        The weak prior on the anchor frame.
    kernel_params : dict
        M-estimator widths (whitened units) by kernel name.
    soft_min_probability : float
        Floor on p before sigma / p.
    mixture_outlier_sigma_m, mixture_iterations, mixture_tol : float, int, float
        The outlier component of ``soft:mixture`` and its EM stopping rule (max change of a responsibility).
    gnc_inlier_probability : float
        GNC inlier threshold as a chi-square probability (0.99 matches GNC's default).
    max_iterations, relative_error_tol, ordering : int, float, str
        Levenberg–Marquardt settings (METIS: see the module docstring).
    init : {"auto", "dead_reckoning", "forward"}
        Smooth-mode initial guess; ``auto`` is ``forward`` above ``warm_start_min_frames`` frames.
    warm_start_fix_spacing_m : float
        That forward pass keeps one used fix per this much odometry (metres): an initial guess need not be the
        exact causal MAP, and at 10 Hz this makes it several times cheaper.
    causal_lag_s : float
        Fixed lag of the causal smoother, seconds of keyframes kept un-marginalised.
    causal_update_interval_s : float
        0 runs the optimiser at every accepted fix (the causal MAP at each keyframe). A positive value buffers
        fixes and runs it at most once per interval: every fix is still used, but frames in between use the last
        run's estimate composed with odometry, so a fix reaches the estimate up to that much later. Default 0.2 s:
        at 10 Hz with most frames accepted it is about twice as fast as 0 (1,800x vs 830x real time on 36,000
        frames on a loaded 2-core machine, benchmarks/bench_graph.py) for the same accuracy.
    relinearize_threshold, relinearize_skip, wildfire_threshold : float, int, float
        iSAM2 settings inside the fixed-lag smoother. GTSAM's default wildfire threshold (1e-3) stops the
        back-substitution early, which on a long chain under position-only fixes left the newest heading a few
        mrad off the batch answer; 0 propagates every update.
    position_sigma : {"sampled", "full", "none"}
        Smooth-mode sigma (see the module docstring). Causal mode always propagates, unless ``"none"``.
    sigma_samples : int
        Frames evaluated by ``"sampled"``.
    big_stack_min_frames, stack_bytes : int
        Batch solves on more frames run in a worker thread with this stack size (belt and braces next to METIS).
    hoq_history_m, hoq_start_m : float
        HoQ window and start offset (spec §6.3–6.4).
    """

    odom_sigma0: tuple[float, float, float] = (0.005, 0.005, 0.002)
    odom_sigma_per_m: tuple[float, float, float] = (0.02, 0.01, 0.01)
    use_odom_covariance: bool = True
    fix_factor: Literal["position", "pose"] = "position"
    fix_sigma_m: float | None = None
    fix_sigma_scale: float = 1.0
    fix_yaw_sigma_rad: float = 0.3
    heading_prior_sigma_rad: float = 0.5
    anchor_position_sigma_m: float = 100.0
    kernel_params: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_KERNEL_PARAMS))
    soft_min_probability: float = 0.02
    mixture_outlier_sigma_m: float = 30.0
    mixture_iterations: int = 8
    mixture_tol: float = 1e-3
    gnc_inlier_probability: float = 0.99
    max_iterations: int = 100
    relative_error_tol: float = 1e-5
    ordering: str = "METIS"
    init: Literal["auto", "dead_reckoning", "forward"] = "auto"
    warm_start_min_frames: int = 5000
    warm_start_fix_spacing_m: float = 2.0
    causal_lag_s: float = 5.0
    causal_update_interval_s: float = 0.2
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 10
    wildfire_threshold: float = 0.0
    position_sigma: Literal["sampled", "full", "none"] = "sampled"
    sigma_samples: int = 256
    big_stack_min_frames: int = 20000
    stack_bytes: int = 512 * 1024 * 1024
    hoq_history_m: float = 1.5
    hoq_start_m: float = 10.0

    def sigma_for(self, obs: VPRObservations) -> float:
        """The VPR fix sigma for ``obs``, metres."""
        s = self.fix_sigma_m if self.fix_sigma_m is not None else self.fix_sigma_scale * obs.tolerance_m
        if not np.isfinite(s) or s <= 0:
            raise VprfuseError(f"config: fix_sigma_m must be a positive number of metres, got {s}")
        return float(s)


# --------------------------------------------------------------------------------------------------------------
# SE(2) in numpy (vectorised), in GTSAM's conventions: tangent (x, y, theta), right perturbation.


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` for poses (x m, y m, yaw rad), shapes (..., 3) broadcasting."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, _wrap(a[..., 2] + b[..., 2])], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 * b`` (GTSAM ``Pose2.between``), shapes (..., 3) broadcasting."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(b[..., 2] - a[..., 2])], axis=-1)


def _adjoint(p: np.ndarray) -> np.ndarray:
    """GTSAM ``Pose2.AdjointMap`` of poses (..., 3) -> (..., 3, 3)."""
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    ad = np.zeros(p.shape[:-1] + (3, 3))
    ad[..., 0, 0], ad[..., 0, 1], ad[..., 0, 2] = c, -s, p[..., 1]
    ad[..., 1, 0], ad[..., 1, 1], ad[..., 1, 2] = s, c, -p[..., 0]
    ad[..., 2, 2] = 1.0
    return ad


def _inverse(p: np.ndarray) -> np.ndarray:
    return between(p, np.zeros_like(p))


def _transform_cov(ad: np.ndarray, cov: np.ndarray) -> np.ndarray:
    return ad @ cov @ np.swapaxes(ad, -1, -2)


def odometry_step_covariance(obs: VPRObservations, config: GraphConfig) -> np.ndarray:
    """Covariance of each odometry step (frame i-1 to i) in the robot frame, shape (N, 3, 3); row 0 is zero.

    From ``obs.odom_covariance`` when present and ``config.use_odom_covariance``, else diagonal with sigma
    ``odom_sigma0 + odom_sigma_per_m * step_length_m``.

    Raises
    ------
    VprfuseError
        A supplied covariance is not symmetric positive definite.
    """
    n = len(obs)
    if obs.odom_covariance is not None and config.use_odom_covariance:
        q = np.array(obs.odom_covariance, dtype=np.float64)
        q[0] = 0.0
        if n > 1:
            sym = np.allclose(q[1:], np.swapaxes(q[1:], -1, -2), atol=1e-12, rtol=1e-6)
            eig = np.linalg.eigvalsh(0.5 * (q[1:] + np.swapaxes(q[1:], -1, -2)))
            if not sym or np.any(eig <= 0):
                bad = np.flatnonzero(eig.min(axis=1) <= 0)[:5] + 1
                raise VprfuseError(
                    f"observations: field 'odom_covariance' must be symmetric positive definite per step; "
                    f"rows {bad.tolist() if len(bad) else 'asymmetric'} are not"
                )
        return q
    step = np.zeros(n)
    step[1:] = np.linalg.norm(np.diff(obs.odom_xyyaw[:, :2], axis=0), axis=1)
    sig = np.asarray(config.odom_sigma0)[None, :] + np.asarray(config.odom_sigma_per_m)[None, :] * step[:, None]
    if np.any(sig <= 0):
        raise VprfuseError("config: odom_sigma0 + odom_sigma_per_m * step must be positive (x, y, yaw)")
    q = np.zeros((n, 3, 3))
    q[:, [0, 1, 2], [0, 1, 2]] = sig**2
    q[0] = 0.0
    return q


def _world_cumulative_cov(odom: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Running sum of each step's noise mapped to the odometry frame, shape (N, 3, 3) (see relative_covariance)."""
    return np.cumsum(_transform_cov(_adjoint(odom), q), axis=0)


def relative_covariance(odom: np.ndarray, cum: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Covariance of the composed odometry from frame a to frame c, in the frame of c, shape (M, 3, 3).

    Step j's noise e_j (right perturbation, frame j) moves every later pose by Exp(Ad(odom_j) e_j) on the left, so
    to first order the relative pose a -> c carries Ad(odom_c)^-1 [sum_{a<j<=c} Ad(odom_j) Q_j Ad(odom_j)^T]
    Ad(odom_c)^-T: a difference of one running sum ``cum``, hence vectorised.
    """
    ad_inv = _adjoint(_inverse(odom[c]))
    return _transform_cov(ad_inv, cum[c] - cum[a])


def _position_sigma(cov: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(0.5 * (cov[..., 0, 0] + cov[..., 1, 1]), 0.0))


# --------------------------------------------------------------------------------------------------------------
# Factors


def _kernel_model(base: gtsam.noiseModel.Base, kernel: str | None, config: GraphConfig) -> gtsam.noiseModel.Base:
    if kernel is None:
        return base
    k = float(config.kernel_params.get(kernel, DEFAULT_KERNEL_PARAMS[kernel]))
    est = {
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
        "dcs": gtsam.noiseModel.mEstimator.DCS,
        "gm": gtsam.noiseModel.mEstimator.GemanMcClure,
        "tukey": gtsam.noiseModel.mEstimator.Tukey,
    }[kernel].Create(k)
    return gtsam.noiseModel.Robust.Create(est, base)


def _fix_factor(i: int, pose: np.ndarray, sigma_m: float, kernel: str | None, config: GraphConfig) -> Any:
    if config.fix_factor == "pose":
        base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_m, sigma_m, config.fix_yaw_sigma_rad]))
        return gtsam.PriorFactorPose2(X(i), gtsam.Pose2(*pose), _kernel_model(base, kernel, config))
    base = gtsam.noiseModel.Isotropic.Sigma(2, sigma_m)
    return gtsam.PoseTranslationPrior2D(X(i), np.array(pose[:2]), _kernel_model(base, kernel, config))


def _anchor_factor(i: int, pose: np.ndarray, config: GraphConfig) -> Any:
    s = config.anchor_position_sigma_m
    model = gtsam.noiseModel.Diagonal.Sigmas(np.array([s, s, config.heading_prior_sigma_rad]))
    return gtsam.PriorFactorPose2(X(i), gtsam.Pose2(*pose), model)


def _cov_model(cov: np.ndarray) -> gtsam.noiseModel.Base:
    if cov[0, 1] == 0 and cov[0, 2] == 0 and cov[1, 2] == 0:
        return gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(cov)))
    return gtsam.noiseModel.Gaussian.Covariance(cov)


def _odometry_graph(odom: np.ndarray, q: np.ndarray, f0: int, anchor_pose: np.ndarray, config: GraphConfig):
    """Anchor prior (factor 0) and the odometry chain from frame f0 (factors 1..N-1-f0)."""
    g = gtsam.NonlinearFactorGraph()
    g.add(_anchor_factor(f0, anchor_pose, config))
    rel = between(odom[f0:-1], odom[f0 + 1 :])
    diag = np.all(q[:, [0, 0, 1], [1, 2, 2]] == 0, axis=1)
    sig = np.sqrt(np.maximum(np.diagonal(q, axis1=1, axis2=2), 0.0))
    for k, i in enumerate(range(f0 + 1, len(odom))):
        model = gtsam.noiseModel.Diagonal.Sigmas(sig[i]) if diag[i] else gtsam.noiseModel.Gaussian.Covariance(q[i])
        g.add(gtsam.BetweenFactorPose2(X(i - 1), X(i), gtsam.Pose2(*rel[k]), model))
    return g


def _values(poses: np.ndarray, first: int) -> gtsam.Values:
    v = gtsam.Values()
    for k, p in enumerate(poses):
        v.insert(X(first + k), gtsam.Pose2(p[0], p[1], p[2]))
    return v


def _extract(values: gtsam.Values, n: int) -> np.ndarray:
    out = np.asarray(gtsam.utilities.extractPose2(values), dtype=np.float64).reshape(-1, 3)
    if len(out) != n:
        raise RuntimeError(f"expected {n} poses, optimiser returned {len(out)}")
    return out


def _run(fn: Callable[[], T], big: bool, stack_bytes: int) -> T:
    """Call ``fn`` here, or in a worker thread with a large stack for long chains (recursive elimination)."""
    if not big:
        return fn()
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # re-raised in the caller's thread
            box["error"] = exc

    old = threading.stack_size(stack_bytes)
    try:
        worker = threading.Thread(target=target, name="vprfuse-graph-solve")
        worker.start()
    finally:
        threading.stack_size(old)
    worker.join()
    if "error" in box:
        raise box["error"]
    return box["value"]


def _lm_params(config: GraphConfig) -> gtsam.LevenbergMarquardtParams:
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(config.max_iterations)
    p.setRelativeErrorTol(config.relative_error_tol)
    p.setOrderingType(config.ordering)
    p.setVerbosityLM("SILENT")
    return p


# --------------------------------------------------------------------------------------------------------------
# Problem set-up shared by both modes


@dataclass
class _Problem:
    obs: VPRObservations
    policy: Policy
    config: GraphConfig
    fix_frames: np.ndarray  # frames >= f0 whose fix is in the graph, ascending, starts with f0
    fix_sigma: np.ndarray  # (N,) metres, before EM reweighting
    f0: int
    q: np.ndarray  # (N, 3, 3)
    cum: np.ndarray  # (N, 3, 3)
    sigma_m: float


def _problem(obs: VPRObservations, policy: Policy, config: GraphConfig) -> _Problem | None:
    mask = policy.fix_mask(obs)
    anchor = np.flatnonzero(policy.anchor_mask(obs))
    sigma_m = config.sigma_for(obs)
    if len(anchor) == 0:
        return None
    f0 = int(anchor[0])
    fixes = np.flatnonzero(mask)
    fixes = fixes[fixes >= f0]
    q = odometry_step_covariance(obs, config)
    return _Problem(
        obs=obs,
        policy=policy,
        config=config,
        fix_frames=fixes,
        fix_sigma=policy.fix_sigma_m(obs, sigma_m, config.soft_min_probability),
        f0=f0,
        q=q,
        cum=_world_cumulative_cov(obs.odom_xyyaw, q),
        sigma_m=sigma_m,
    )


def _not_localized(obs: VPRObservations, policy: str, mode: str, info: dict[str, Any]) -> Estimate:
    n = len(obs)
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=np.full((n, 3), np.nan),
        localized=np.zeros(n, dtype=bool),
        position_sigma_m=np.full(n, np.nan),
        ref_index=None,
        policy=policy,
        mode=mode,
        info={"n_fixes": 0, "anchor_frame": None, **info},
    )


def _dead_reckoning(pb: _Problem) -> np.ndarray:
    """Odometry re-expressed in the map frame, anchored at the first fix's reference pose, frames f0.. (M, 3)."""
    odom = pb.obs.odom_xyyaw
    return compose(pb.obs.match_xyyaw[pb.f0], between(odom[pb.f0], odom[pb.f0 :]))


def _responsibility(r2: np.ndarray, p: np.ndarray, sigma_in2: np.ndarray, sigma_out2: float) -> np.ndarray:
    """Posterior inlier probability of a 2-D residual under p N(0, s_in^2 I) + (1 - p) N(0, s_out^2 I)."""
    log_in = np.log(np.maximum(p, 1e-12)) - np.log(sigma_in2) - 0.5 * r2 / sigma_in2
    log_out = np.log(np.maximum(1 - p, 1e-12)) - np.log(sigma_out2) - 0.5 * r2 / sigma_out2
    return 1.0 / (1.0 + np.exp(np.clip(log_out - log_in, -700, 700)))


# --------------------------------------------------------------------------------------------------------------
# Causal mode: keyframes at accepted fixes in a fixed-lag smoother


def _causal(pb: _Problem, kernel: str | None, want_sigma: bool) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    obs, cfg = pb.obs, pb.config
    odom, n = obs.odom_xyyaw, len(obs)
    kf = pb.fix_frames
    match = obs.match_xyyaw
    mixture = pb.policy.weighting == "mixture"
    prob = obs.probability if obs.probability is not None else np.ones(n)
    rel = between(odom[kf[:-1]], odom[kf[1:]])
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
            g.add(_anchor_factor(c, match[c], cfg))
        else:
            pred = prev.compose(rel_pose[m - 1])
            g.add(gtsam.BetweenFactorPose2(X(int(kf[m - 1])), X(c), rel_pose[m - 1], _cov_model(rel_cov[m - 1])))
            if mixture:
                # E-step at arrival: innovation against the odometry prediction (the newest odometry only).
                r2 = (match[c, 0] - pred.x()) ** 2 + (match[c, 1] - pred.y()) ** 2
                w = float(_responsibility(np.array(r2), prob[c], pb.sigma_m**2 + rel_var[m - 1], s_out2))
                weights[m] = w
                sig = pb.sigma_m / np.sqrt(max(w, 1e-8))
        g.add(_fix_factor(c, match[c], sig, kernel, cfg))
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
    t_ak = between(odom[a], odom[frames])
    xyyaw[pb.f0 :] = compose(np.asarray(upd_est)[last], t_ak)
    if want_sigma:
        cov_run = np.asarray(upd_cov)[last]
        cov = _transform_cov(_adjoint(_inverse(t_ak)), cov_run) + relative_covariance(odom, pb.cum, a, frames)
        sigma[pb.f0 :] = _position_sigma(cov)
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


# --------------------------------------------------------------------------------------------------------------
# Smooth mode: batch LM / GNC over the whole log


def _solve_lm(graph: gtsam.NonlinearFactorGraph, init: gtsam.Values, cfg: GraphConfig, big: bool):
    def fn():
        opt = gtsam.LevenbergMarquardtOptimizer(graph, init, _lm_params(cfg))
        res = opt.optimize()
        return res, opt.iterations()

    return _run(fn, big, cfg.stack_bytes)


def _fix_graph(pb: _Problem, sigmas: np.ndarray, kernel: str | None, keep: np.ndarray | None = None):
    g = gtsam.NonlinearFactorGraph()
    match = pb.obs.match_xyyaw
    for k, i in enumerate(pb.fix_frames):
        if keep is None or keep[k]:
            g.add(_fix_factor(int(i), match[i], float(sigmas[k]), kernel, pb.config))
    return g


def _smooth(pb: _Problem, init_poses: np.ndarray) -> tuple[np.ndarray, gtsam.NonlinearFactorGraph, gtsam.Values, dict]:
    obs, cfg, pol = pb.obs, pb.config, pb.policy
    n_var = len(obs) - pb.f0
    big = n_var >= cfg.big_stack_min_frames
    info: dict[str, Any] = {}
    t0 = time.perf_counter()
    base = _odometry_graph(obs.odom_xyyaw, pb.q, pb.f0, obs.match_xyyaw[pb.f0], cfg)
    n_known = base.size()
    sig = pb.fix_sigma[pb.fix_frames]
    values = _values(init_poses, pb.f0)
    info["build_s"] = time.perf_counter() - t0
    iters = 0
    t0 = time.perf_counter()

    def full(kernel: str | None, sigmas: np.ndarray = sig) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        g.push_back(base)
        g.push_back(_fix_graph(pb, sigmas, kernel))
        return g

    if pol.solver == "gnc":
        graph = full(None)

        def gnc():
            lm = _lm_params(cfg)
            p = gtsam.GncLMParams(lm)
            p.setLossType(gtsam.GncLossType.TLS)
            p.setKnownInliers(list(range(n_known)))
            opt = gtsam.GncLMOptimizer(graph, values, p)
            opt.setInlierCostThresholdsAtProbability(cfg.gnc_inlier_probability)
            return opt.optimize(), np.asarray(opt.getWeights())

        result, w = _run(gnc, big, cfg.stack_bytes)
        fix_w = w[n_known:]
        info["gnc_outliers"] = int(np.sum(fix_w < 0.5))
    elif pol.weighting == "mixture":
        # Generalised EM: M-step = LM with sigma / sqrt(w); E-step = responsibilities at the new solution.
        assert obs.probability is not None
        p_fix = np.clip(obs.probability[pb.fix_frames], cfg.soft_min_probability, 1.0)
        graph = full(pol.kernel, sig)  # sigma / p start (inflation)
        result, it = _solve_lm(graph, values, cfg, big)
        iters += it
        w = np.ones(len(sig))
        match_xy = obs.match_xyyaw[pb.fix_frames, :2]
        n_em = 0
        for _ in range(cfg.mixture_iterations):
            n_em += 1
            pos = _extract(result, n_var)[pb.fix_frames - pb.f0, :2]
            r2 = np.sum((pos - match_xy) ** 2, axis=1)
            w_new = _responsibility(r2, p_fix, np.full(len(r2), pb.sigma_m**2), cfg.mixture_outlier_sigma_m**2)
            change = float(np.max(np.abs(w_new - w))) if len(w) else 0.0
            w = w_new
            graph = full(pol.kernel, pb.sigma_m / np.sqrt(np.maximum(w, 1e-8)))
            result, it = _solve_lm(graph, result, cfg, big)
            iters += it
            if change < cfg.mixture_tol:
                break
        info["em_iterations"] = n_em
        info["mean_inlier_weight"] = float(w.mean()) if len(w) else float("nan")
    else:
        kernel = pol.kernel
        if kernel in REDESCENDING:
            # Redescending kernels lock in wrong decisions far from the answer: pre-solve with Cauchy.
            result, it = _solve_lm(full("cauchy"), values, cfg, big)
            iters += it
            values = result
        graph = full(kernel)
        result, it = _solve_lm(graph, values, cfg, big)
        iters += it
    info["solve_s"] = time.perf_counter() - t0
    info["iterations"] = iters
    info["graph_error"] = float(graph.error(result))
    return _extract(result, n_var), graph, result, info


def _smooth_sigma(pb: _Problem, graph, result, n_var: int) -> np.ndarray:
    cfg = pb.config
    if cfg.position_sigma == "full" or n_var <= cfg.sigma_samples:
        idx = np.arange(n_var)
    else:
        idx = np.unique(np.linspace(0, n_var - 1, cfg.sigma_samples).round().astype(int))

    def fn() -> np.ndarray:
        marg = gtsam.Marginals(graph, result)
        return np.array([_position_sigma(marg.marginalCovariance(X(pb.f0 + int(k)))) for k in idx])

    vals = _run(fn, n_var >= cfg.big_stack_min_frames, cfg.stack_bytes)
    return np.interp(np.arange(n_var), idx, vals)


# --------------------------------------------------------------------------------------------------------------
# HoQ as a graph


def hoq_best_fix(
    odometer_m: np.ndarray,
    match_distance: np.ndarray,
    accepted: np.ndarray,
    history_m: float = 1.5,
    start_m: float = 10.0,
) -> np.ndarray:
    """Frame of the best verified fix in each frame's HoQ history, shape (N,) int, -1 where none.

    Window and choice as spec §6.4–6.5: the window of decision frame j is frames s..j inclusive, ``s`` from
    :func:`vprfuse.fusion.core.hoq.hoq_windows`; b = the accepted frame of least match distance in it (first on ties). Frames
    before the first decision index (§6.3) get -1.
    """
    from vprfuse.fusion.core.hoq import first_decision_index, hoq_best_in_window, hoq_windows

    w = np.asarray(odometer_m, dtype=np.float64)
    starts = np.asarray(hoq_windows(w, history_m), dtype=np.int64)
    frames = np.arange(first_decision_index(w, history_m, start_m), len(w))
    best = np.full(len(w), -1, dtype=np.int64)
    best[frames] = hoq_best_in_window(
        np.asarray(match_distance, dtype=np.float64), np.asarray(accepted, dtype=bool), starts, frames
    )
    return best


def _solve_1d_subgraph(s_fix: float, increments: np.ndarray) -> float:
    """MAP of the newest of a scalar chain: PriorFactorDouble at the fix, BetweenFactorDouble per increment."""
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    unit = gtsam.noiseModel.Isotropic.Sigma(1, 1.0)
    g.add(gtsam.PriorFactorDouble(S(0), s_fix, unit))
    v.insert(S(0), s_fix)
    run = s_fix
    for k, du in enumerate(increments, start=1):
        g.add(gtsam.BetweenFactorDouble(S(k - 1), S(k), float(du), unit))
        run += float(du)
        v.insert(S(k), run)
    res = gtsam.GaussNewtonOptimizer(g, v, gtsam.GaussNewtonParams()).optimize()
    return res.atDouble(S(len(increments)))


def hoq_along_track(
    odometer_m: np.ndarray,
    match_index: np.ndarray,
    match_distance: np.ndarray,
    accepted: np.ndarray,
    ref_arclength_m: np.ndarray,
    history_m: float = 1.5,
    start_m: float = 10.0,
) -> np.ndarray:
    """HoQ as a 1-D factor graph: the estimated reference index per query, shape (N,) int, -1 = no estimate.

    At decision frame j: the sub-graph holds one scalar (arc length, m) per frame b..j, a ``PriorFactorDouble`` at
    ``ref_arclength_m[match_index[b]]`` for the best verified fix b of the history (:func:`hoq_best_fix`) and a
    ``BetweenFactorDouble`` per odometer increment; its MAP at j is ``s_ref[m_b] + (w_j - w_b)`` and the estimate is
    the nearest reference arc length (no wrap-around), exactly as :func:`vprfuse.fusion.core.hoq.hoq_reference`.
    """
    w = np.asarray(odometer_m, dtype=np.float64)
    s_ref = np.asarray(ref_arclength_m, dtype=np.float64)
    mi = np.asarray(match_index, dtype=np.int64)
    best = hoq_best_fix(w, match_distance, accepted, history_m, start_m)
    out = np.full(len(w), -1, dtype=np.int64)
    for j in np.flatnonzero(best >= 0):
        b = int(best[j])
        s_j = _solve_1d_subgraph(float(s_ref[mi[b]]), np.diff(w[b : j + 1]))
        out[j] = int(np.argmin(np.abs(s_ref - s_j)))
    return out


def hoq_subgraph(
    obs: VPRObservations, j: int, b: int, config: GraphConfig = GraphConfig()
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The 2-D HoQ sub-graph of decision frame ``j`` with best verified fix ``b`` (b <= j).

    ``PriorFactorPose2`` on ``X(b)`` at the matched reference pose (sigmas fix sigma, fix sigma,
    ``fix_yaw_sigma_rad``) and the odometry chain ``X(b) .. X(j)``. The ``hoq`` policy returns its MAP at ``X(j)`` in
    closed form (a tree with one full-pose prior: the composition), which this graph lets a test check.
    """
    sig = config.sigma_for(obs)
    q = odometry_step_covariance(obs, config)
    g = gtsam.NonlinearFactorGraph()
    model = gtsam.noiseModel.Diagonal.Sigmas(np.array([sig, sig, config.fix_yaw_sigma_rad]))
    g.add(gtsam.PriorFactorPose2(X(b), gtsam.Pose2(*obs.match_xyyaw[b]), model))
    odom = obs.odom_xyyaw
    for i in range(b + 1, j + 1):
        g.add(gtsam.BetweenFactorPose2(X(i - 1), X(i), gtsam.Pose2(*between(odom[i - 1], odom[i])), _cov_model(q[i])))
    init = compose(obs.match_xyyaw[b], between(odom[b], odom[b : j + 1]))
    return g, _values(init, b)


def _hoq(obs: VPRObservations, policy: Policy, cfg: GraphConfig) -> Estimate:
    """The ``hoq`` policy in 2-D: per frame, the MAP of :func:`hoq_subgraph` (closed form), causal by construction.

    Where 2-D differs from the 1-D reference: the estimate follows the odometry *geometry* from the reference pose
    of the best fix, not the route's arc length, so (i) the direction of travel comes from that reference pose's
    yaw (a query driving the route backwards goes the wrong way, where 1-D always advances along the route), (ii)
    the reference's lateral position is kept and odometry heading error adds lateral offset (1-D projects onto the
    route), and (iii) on curves the chord and the arc differ. ``ref_index`` is the reference frame nearest to the
    estimated position (Euclidean), which on a straight route equals the 1-D answer.
    """
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    mask = policy.fix_mask(obs)
    n = len(obs)
    best = hoq_best_fix(obs.odometer_m, obs.match_distance, mask, cfg.hoq_history_m, cfg.hoq_start_m)
    loc = best >= 0
    xyyaw = np.full((n, 3), np.nan)
    sigma = np.full(n, np.nan)
    ref_index = np.full(n, -1, dtype=np.int64)
    if loc.any():
        j = np.flatnonzero(loc)
        b = best[j]
        odom = obs.odom_xyyaw
        t_bj = between(odom[b], odom[j])
        xyyaw[j] = compose(obs.match_xyyaw[b], t_bj)
        sig = cfg.sigma_for(obs)
        p_b = np.diag([sig**2, sig**2, cfg.fix_yaw_sigma_rad**2])
        q = odometry_step_covariance(obs, cfg)
        cum = _world_cumulative_cov(odom, q)
        cov = _transform_cov(_adjoint(_inverse(t_bj)), p_b) + relative_covariance(odom, cum, b, j)
        sigma[j] = _position_sigma(cov)
        _, ref_index[j] = cKDTree(obs.ref_xyyaw[:, :2]).query(xyyaw[j, :2])
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=xyyaw,
        localized=loc,
        position_sigma_m=sigma,
        ref_index=ref_index,
        policy=policy.name,
        mode="causal",
        info={"n_fixes": int(np.unique(best[loc]).size), "total_s": time.perf_counter() - t0},
    )


# --------------------------------------------------------------------------------------------------------------
# Entry point


def localize(
    obs: VPRObservations, policy: str = "gated", mode: str = "smooth", config: GraphConfig = GraphConfig()
) -> Estimate:
    """Localize one query traverse with the factor graph under a gating policy.

    Parameters
    ----------
    obs : VPRObservations
        Odometry, VPR matches and the monitors' verdicts/probability for N query frames.
    policy : str
        A name of :func:`available_policies` (or ``hoq:<gate>``).
    mode : {"smooth", "causal"}
        Batch over the whole log, or estimates that use data up to each frame only. ``hoq`` is causal by
        construction and needs ``mode="causal"``; ``gnc`` policies run in ``smooth`` mode only.
    config : GraphConfig
        Noise models, kernels, optimiser and sigma settings.

    Returns
    -------
    Estimate
        ``xyyaw`` (N, 3) in the map frame, NaN and ``localized`` False before the anchor (first accepted fix) or
        everywhere when no fix is accepted; ``position_sigma_m`` (N,) metres (NaN where not computed); ``info``
        with ``n_fixes``, ``anchor_frame``, timings (s) and solver diagnostics.

    Raises
    ------
    VprfuseError
        Unknown policy or mode, missing verdicts/probability for the policy, a policy/mode pair not supported.
    """
    pol = get_policy(policy)
    if mode not in ("smooth", "causal"):
        raise VprfuseError(f"localize: mode must be 'smooth' or 'causal', got {mode!r}")
    if pol.solver == "hoq":
        if mode != "causal":
            raise VprfuseError(f"localize: policy {policy!r} is causal by construction; call it with mode='causal'")
        return _hoq(obs, pol, config)
    if pol.solver == "gnc" and mode == "causal":
        raise VprfuseError(f"localize: policy {policy!r} (GNC) runs in mode='smooth' only; no incremental GNC in gtsam")
    t_start = time.perf_counter()
    pb = _problem(obs, pol, config)
    if pb is None:
        return _not_localized(obs, policy, mode, {"total_s": time.perf_counter() - t_start})
    n = len(obs)
    want_sigma = config.position_sigma != "none"
    info: dict[str, Any] = {"n_fixes": int(len(pb.fix_frames)), "anchor_frame": pb.f0}
    xyyaw = np.full((n, 3), np.nan)
    sigma = np.full(n, np.nan)
    if mode == "causal":
        est, sig, cinfo = _causal(pb, pol.kernel, want_sigma)
        xyyaw[pb.f0 :], sigma[pb.f0 :] = est[pb.f0 :], sig[pb.f0 :]
        info.update(cinfo)
    else:
        n_var = n - pb.f0
        init = config.init
        if init == "auto":
            init = "forward" if n_var > config.warm_start_min_frames else "dead_reckoning"
        t0 = time.perf_counter()
        if init == "forward":
            # A causal pass with a Cauchy kernel as the initial guess, whatever the policy: a Gaussian forward pass
            # is yanked tens of metres by each false accept, a worse start than dead reckoning.
            weighting = "inflate" if pol.weighting == "mixture" else pol.weighting
            # One fix per warm_start_fix_spacing_m of odometry is enough to find the basin, and cheap.
            fwd_pol = replace(pol, solver="lm", kernel="cauchy", weighting=weighting)
            odo = obs.odometer_m[pb.fix_frames]
            _, first = np.unique(np.floor(odo / max(config.warm_start_fix_spacing_m, 1e-9)), return_index=True)
            fwd_pb = replace(pb, policy=fwd_pol, fix_frames=pb.fix_frames[np.union1d(first, [0])])
            init_poses = _causal(fwd_pb, "cauchy", False)[0][pb.f0 :]
        elif init == "dead_reckoning":
            init_poses = _dead_reckoning(pb)
        else:
            raise VprfuseError(f"config: init must be 'auto', 'dead_reckoning' or 'forward', got {init!r}")
        info["init"] = init
        info["init_s"] = time.perf_counter() - t0
        est, graph, result, sinfo = _smooth(pb, init_poses)
        info.update(sinfo)
        xyyaw[pb.f0 :] = est
        if want_sigma:
            t0 = time.perf_counter()
            sigma[pb.f0 :] = _smooth_sigma(pb, graph, result, n_var)
            info["sigma_s"] = time.perf_counter() - t0
    xyyaw[:, 2] = _wrap(xyyaw[:, 2])
    localized = np.zeros(n, dtype=bool)
    localized[pb.f0 :] = True
    info["total_s"] = time.perf_counter() - t_start
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=xyyaw,
        localized=localized,
        position_sigma_m=sigma,
        ref_index=None,
        policy=policy,
        mode=mode,
        info=info,
    )
