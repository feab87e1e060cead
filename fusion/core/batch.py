"""Smooth mode of the graph back end: batch Levenberg-Marquardt (or GNC) over the whole log.

``soft`` (the ``mixture`` weighting) is generalised EM: each fix is the mixture p N(0, sigma^2) +
(1 - p) N(0, sigma_out^2); each M-step is a warm-started LM solve with sigma / sqrt(w), w the posterior inlier
responsibility, each E-step recomputes w at the new solution. The prior p is the monitor's, the data decide how far
to trust it, and an outlier far from the odometry gets w ~ 0 however many there are. ``soft:inflate`` is only the
first step (sigma / p): an aliasing outlier with p = 0.05 still pulls with sigma = 20 x 0.5 m, and many add up.

Never worse than the start: every policy has one objective (:class:`Objective`: the graph error with the policy's
kernel; the mixture's negative log-likelihood for ``soft``; the truncated-quadratic cost for GNC), evaluated at
the start and at the solution, and the better of the two is kept (``info["kept"]``).

Solver failures (GTSAM raises ``IndeterminantLinearSystemException`` as RuntimeError) are handled where they occur:
LM is retried with a weak regularising prior on every pose, then with a QR factorisation; the marginals fall back to
a regularised graph, then to no sigma. Each step is recorded in ``info["solver_events"]`` and logged;
a solve that fails every step raises :class:`~vprfuse.errors.SolverError`.

Position sigma: sqrt of the mean of the x and y marginal variances, metres, from ``gtsam.Marginals``; every frame
costs about 0.5 ms, so ``"sampled"`` evaluates ``sigma_samples`` evenly spaced frames (every frame when the log is
shorter) and interpolates linearly between them (it can miss the dip at a fix); ``"full"`` evaluates every frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from scipy.stats import chi2 as _chi2

from vprfuse.errors import SolverError
from vprfuse.fusion.core.config import GraphConfig
from vprfuse.fusion.core.factors import (
    SOLVER_EXCEPTIONS,
    extract_poses,
    fix_factor,
    lm_params,
    odometry_graph,
    position_sigma,
    record_solver_event,
    regularising_prior,
    run_with_stack,
    values_from,
)
from vprfuse.fusion.core.odometry_bias import corrected_odometry
from vprfuse.fusion.core.policies import REDESCENDING
from vprfuse.fusion.core.problem import GraphProblem, responsibility

__all__ = ["Objective", "batch_sigma", "objective", "odometry_base", "solve_batch", "solve_lm"]

#: Sigmas (m, m, rad) of the regularising prior a failed solve is retried with: far weaker than any real constraint.
REGULARISING_SIGMAS = (1e3, 1e3, 10.0)
#: The marginals' last resort: still far weaker than a fix or the odometry, it bounds an ill-conditioned covariance.
STRONG_REGULARISING_SIGMAS = (100.0, 100.0, 1.0)


def solve_lm(
    graph: gtsam.NonlinearFactorGraph,
    init: gtsam.Values,
    cfg: GraphConfig,
    big: bool,
    events: list[dict[str, Any]] | None = None,
) -> tuple[gtsam.Values, int]:
    """LM from ``init``; the result and the number of iterations.

    On a GTSAM failure the solve is retried with :func:`~vprfuse.fusion.core.factors.regularising_prior` (and then
    also a QR factorisation); each retry is recorded in ``events``.

    Raises
    ------
    SolverError
        Every attempt failed.
    """
    events = [] if events is None else events

    def attempt(g: gtsam.NonlinearFactorGraph, qr: bool) -> tuple[gtsam.Values, int]:
        def fn():
            params = lm_params(cfg)
            if qr:
                params.setLinearSolverType("MULTIFRONTAL_QR")
            opt = gtsam.LevenbergMarquardtOptimizer(g, init, params)
            res = opt.optimize()
            return res, opt.iterations()

        return run_with_stack(fn, big, cfg.stack_bytes)

    try:
        return attempt(graph, False)
    except SOLVER_EXCEPTIONS as exc:
        record_solver_event(events, "batch LM", "retried with a weak regularising prior on every pose", exc)
    reg = gtsam.NonlinearFactorGraph()
    reg.push_back(graph)
    reg.push_back(regularising_prior(init, REGULARISING_SIGMAS))
    try:
        return attempt(reg, False)
    except SOLVER_EXCEPTIONS as exc:
        record_solver_event(events, "batch LM (regularised)", "retried with a QR factorisation", exc)
    try:
        return attempt(reg, True)
    except SOLVER_EXCEPTIONS as exc:
        record_solver_event(events, "batch LM (regularised, QR)", "giving up", exc)
        raise SolverError(
            f"graph: the batch solve failed even with a regularising prior and QR ({events[-1]['error']})"
        ) from None


def _fix_graph(pb: GraphProblem, sigmas: np.ndarray, kernel: str | None, keep: np.ndarray | None = None):
    g = gtsam.NonlinearFactorGraph()
    match = pb.obs.match_xyyaw
    for k, i in enumerate(pb.fix_frames):
        if keep is None or keep[k]:
            g.add(fix_factor(int(i), match[i], float(sigmas[k]), kernel, pb.config.graph))
    return g


@dataclass
class Objective:
    """The cost a policy's batch solve minimises, as a function of the poses (lower is better).

    Attributes
    ----------
    name : str
        ``"graph"`` (the factor graph's error with the policy's kernel), ``"mixture"`` (odometry error plus the
        negative log-likelihood of each fix under p N(0, s^2) + (1 - p) N(0, s_out^2)) or ``"tls"`` (odometry error
        plus each fix's Gaussian error truncated at GNC's inlier threshold).
    evaluate : callable
        ``gtsam.Values -> float``.
    """

    name: str
    evaluate: Callable[[gtsam.Values], float]


def _fix_r2(pb: GraphProblem, values: gtsam.Values) -> np.ndarray:
    """Squared distance of each fix frame's position in ``values`` to its VPR match, m^2, shape (F,)."""
    pos = extract_poses(values, len(pb.obs) - pb.f0)[pb.fix_frames - pb.f0, :2]
    return np.sum((pos - pb.obs.match_xyyaw[pb.fix_frames, :2]) ** 2, axis=1)


def _fix_probability(pb: GraphProblem) -> np.ndarray:
    """The monitor's probability of each fix, clipped below as the mixture reads it, shape (F,)."""
    assert pb.obs.probability is not None
    return np.clip(pb.obs.probability[pb.fix_frames], pb.config.graph.soft_min_probability, 1.0)


def odometry_base(pb: GraphProblem, bias: np.ndarray | None = None) -> gtsam.NonlinearFactorGraph:
    """The anchor prior and the odometry chain of ``pb``; where ``pb`` estimates the odometry bias and ``bias`` (one
    row per fix frame, from the causal pass) is given, the odometry corrected by it
    (:func:`~vprfuse.fusion.core.odometry_bias.corrected_odometry`)."""
    obs, cfg = pb.obs, pb.config.graph
    odom = obs.odom_xyyaw
    if pb.estimates_bias and bias is not None:
        odom = corrected_odometry(odom, pb.fix_frames, bias, pb.f0)
    return odometry_graph(odom, pb.q, pb.f0, obs.match_xyyaw[pb.f0], cfg)


def objective(pb: GraphProblem, base: gtsam.NonlinearFactorGraph | None = None) -> Objective:
    """The :class:`Objective` of ``pb.policy`` on ``pb``; ``base``: its odometry graph where the caller has built it."""
    cfg, pol = pb.config.graph, pb.policy
    if base is None:
        base = odometry_base(pb)
    sig = pb.fix_sigma[pb.fix_frames]

    def fix_r2(values: gtsam.Values) -> np.ndarray:
        return _fix_r2(pb, values)

    if pol.solver == "gnc":
        thr = 0.5 * float(_chi2.ppf(cfg.gnc_inlier_probability, df=2))

        def tls(values: gtsam.Values) -> float:
            return float(base.error(values)) + float(np.sum(np.minimum(0.5 * fix_r2(values) / sig**2, thr)))

        return Objective("tls", tls)
    if pol.weighting == "mixture":
        p = _fix_probability(pb)
        s_in2, s_out2 = pb.sigma_m**2, cfg.mixture_outlier_sigma_m**2

        def nll(values: gtsam.Values) -> float:
            r2 = fix_r2(values)
            log_in = np.log(np.maximum(p, 1e-12)) - np.log(2 * np.pi * s_in2) - 0.5 * r2 / s_in2
            log_out = np.log(np.maximum(1 - p, 1e-12)) - np.log(2 * np.pi * s_out2) - 0.5 * r2 / s_out2
            return float(base.error(values)) - float(np.sum(np.logaddexp(log_in, log_out)))

        return Objective("mixture", nll)
    graph = gtsam.NonlinearFactorGraph()
    graph.push_back(base)
    graph.push_back(_fix_graph(pb, sig, pol.kernel))
    return Objective("graph", lambda values: float(graph.error(values)))


def solve_batch(
    pb: GraphProblem,
    init_poses: np.ndarray,
    events: list[dict[str, Any]] | None = None,
    warm: bool = True,
    init_bias: np.ndarray | None = None,
) -> tuple[np.ndarray, gtsam.NonlinearFactorGraph, gtsam.Values, dict[str, Any]]:
    """Batch solution of frames f0.. (M, 3) from ``init_poses`` (M, 3); the graph, the GTSAM values, diagnostics.

    ``init_bias``: where ``pb`` estimates the odometry bias, the causal pass's estimate (one row per fix frame); the
    batch takes it as known and smooths the odometry it corrects (the bias as a state of the whole-log graph would
    take a Python factor per frame, and GTSAM's Python factors make each LM iteration quadratic in the frames).

    ``warm``: the start is already a solution (a causal pass), so EM starts with an E-step there; from dead reckoning
    (``warm=False``) it starts from sigma / p instead.

    ``info`` holds ``iterations`` (LM iterations, all stages), ``converged`` (no stage hit ``max_iterations``),
    ``objective`` (its name), ``start_cost`` and ``final_cost`` and ``kept`` (``"solution"``, or ``"start"`` where
    the solver ended above its start).
    """
    obs, cfg, pol = pb.obs, pb.config.graph, pb.policy
    events = [] if events is None else events
    n_var = len(obs) - pb.f0
    big = n_var >= cfg.big_stack_min_frames
    info: dict[str, Any] = {}
    t0 = time.perf_counter()
    base = odometry_base(pb, init_bias)
    n_known = base.size()
    sig = pb.fix_sigma[pb.fix_frames]
    start = values_from(init_poses, pb.f0)
    values = start
    cost = objective(pb, base)  # the same odometry factors, not built a second time
    info["build_s"] = time.perf_counter() - t0
    iters: list[int] = []
    t0 = time.perf_counter()

    def full(kernel: str | None, sigmas: np.ndarray = sig) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        g.push_back(base)
        g.push_back(_fix_graph(pb, sigmas, kernel))
        return g

    def lm(g: gtsam.NonlinearFactorGraph, v: gtsam.Values) -> gtsam.Values:
        res, it = solve_lm(g, v, cfg, big, events)
        iters.append(int(it))
        return res

    if pol.solver == "gnc":
        graph = full(None)

        def gnc():
            p = gtsam.GncLMParams(lm_params(cfg))
            p.setLossType(gtsam.GncLossType.TLS)
            p.setKnownInliers(list(range(n_known)))
            opt = gtsam.GncLMOptimizer(graph, values, p)
            opt.setInlierCostThresholdsAtProbability(cfg.gnc_inlier_probability)
            return opt.optimize(), np.asarray(opt.getWeights())

        try:
            result, w = run_with_stack(gnc, big, cfg.stack_bytes)
        except SOLVER_EXCEPTIONS as exc:
            # GNC's inner solves failed: fall back to LM under a Cauchy kernel, the closest robust cost.
            record_solver_event(events, "GNC", "solved with LM under a Cauchy kernel instead", exc)
            result = lm(full("cauchy"), values)
            w = np.ones(base.size() + len(sig))
        info["gnc_outliers"] = int(np.sum(w[n_known:] < 0.5))
    elif pol.weighting == "mixture":
        # Generalised EM: M-step = LM with sigma / sqrt(w); E-step = responsibilities at the new solution.
        p_fix = _fix_probability(pb)

        def weights_at(v: gtsam.Values) -> np.ndarray:
            r2 = _fix_r2(pb, v)
            return responsibility(r2, p_fix, np.full(len(r2), pb.sigma_m**2), cfg.mixture_outlier_sigma_m**2)

        if warm:
            w = weights_at(values)
            graph = full(pol.kernel, pb.sigma_m / np.sqrt(np.maximum(w, 1e-8)))
        else:
            w = np.ones(len(sig))
            graph = full(pol.kernel, sig)  # sigma / p
        result = lm(graph, values)
        n_em = 1
        for _ in range(cfg.mixture_iterations):
            w_new = weights_at(result)
            change = float(np.max(np.abs(w_new - w))) if len(w) else 0.0
            w = w_new
            if change < cfg.mixture_tol:
                break
            n_em += 1
            graph = full(pol.kernel, pb.sigma_m / np.sqrt(np.maximum(w, 1e-8)))
            result = lm(graph, result)
        info["em_iterations"] = n_em
        info["mean_inlier_weight"] = float(w.mean()) if len(w) else float("nan")
    else:
        kernel = pol.kernel
        if kernel in REDESCENDING:
            # Redescending kernels lock in wrong decisions far from the answer: pre-solve with Cauchy.
            values = lm(full("cauchy"), values)
        graph = full(kernel)
        result = lm(graph, values)
    info["solve_s"] = time.perf_counter() - t0
    info["iterations"] = int(sum(iters))
    info["converged"] = bool(all(it < cfg.max_iterations for it in iters))
    start_cost, final_cost = cost.evaluate(start), cost.evaluate(result)
    info.update(objective=cost.name, start_cost=start_cost, final_cost=final_cost)
    if not final_cost <= start_cost:  # also catches NaN
        result = start
        info["kept"] = "start"
    else:
        info["kept"] = "solution"
    info["graph_error"] = float(graph.error(result))
    return extract_poses(result, n_var), graph, result, info


def batch_sigma(
    pb: GraphProblem,
    graph: gtsam.NonlinearFactorGraph,
    result: gtsam.Values,
    n_var: int,
    events: list[dict[str, Any]] | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Position sigma of frames f0.. (M,), metres, from the marginals (sampled or full, see the module), and the
    anchor frame's marginal covariance (3, 3) in its own frame; NaN and None where the marginals cannot be computed
    even with a regularising prior (recorded in ``events``)."""
    cfg = pb.config.graph
    events = [] if events is None else events
    if cfg.position_sigma == "full" or n_var <= cfg.sigma_samples:
        idx = np.arange(n_var)
    else:
        idx = np.unique(np.linspace(0, n_var - 1, cfg.sigma_samples).round().astype(int))

    def fn(g: gtsam.NonlinearFactorGraph) -> Callable[[], np.ndarray]:
        def run() -> np.ndarray:
            marg = gtsam.Marginals(g, result)
            return np.array([marg.marginalCovariance(X(pb.f0 + int(k))) for k in idx])

        return run

    def regularised(sigmas: tuple[float, float, float]) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        g.push_back(graph)
        g.push_back(regularising_prior(result, sigmas))
        return g

    attempts = (
        (lambda: graph, "marginals", "retried with a weak regularising prior on every pose"),
        (lambda: regularised(REGULARISING_SIGMAS), "marginals (regularised)", "retried with a stronger one"),
        (lambda: regularised(STRONG_REGULARISING_SIGMAS), "marginals (regularised 100 m)", "position sigma left NaN"),
    )
    big = n_var >= cfg.big_stack_min_frames
    for make, stage, action in attempts:
        try:
            covs = run_with_stack(fn(make()), big, cfg.stack_bytes)
            return np.interp(np.arange(n_var), idx, position_sigma(covs)), covs[0]
        except SOLVER_EXCEPTIONS as exc:
            record_solver_event(events, stage, action, exc)
    return np.full(n_var, np.nan), None
