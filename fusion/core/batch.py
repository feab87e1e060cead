"""Smooth mode of the graph back end: batch Levenberg-Marquardt (or GNC) over the whole log.

``soft`` (the ``mixture`` weighting) is generalised EM: each fix is the mixture p N(0, sigma^2) +
(1 - p) N(0, sigma_out^2); each M-step is a warm-started LM solve with sigma / sqrt(w), w the posterior inlier
responsibility, each E-step recomputes w at the new solution. The prior p is the monitor's, the data decide how far
to trust it, and an outlier far from the odometry gets w ~ 0 however many there are. ``soft:inflate`` is only the
first step (sigma / p): an aliasing outlier with p = 0.05 still pulls with sigma = 20 x 0.5 m, and many add up.

Position sigma: sqrt of the mean of the x and y marginal variances, metres, from ``gtsam.Marginals``; every frame
costs about 0.5 ms, so ``"sampled"`` evaluates ``sigma_samples`` evenly spaced frames (every frame when the log is
shorter) and interpolates linearly between them (it can miss the dip at a fix); ``"full"`` evaluates every frame.
"""

from __future__ import annotations

import time
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from vprfuse.fusion.core.config import GraphConfig
from vprfuse.fusion.core.factors import (
    extract_poses,
    fix_factor,
    lm_params,
    odometry_graph,
    position_sigma,
    run_with_stack,
    values_from,
)
from vprfuse.fusion.core.policies import REDESCENDING
from vprfuse.fusion.core.problem import GraphProblem, responsibility

__all__ = ["batch_sigma", "solve_batch", "solve_lm"]


def solve_lm(graph: gtsam.NonlinearFactorGraph, init: gtsam.Values, cfg: GraphConfig, big: bool):
    """LM from ``init``; the result and the number of iterations."""

    def fn():
        opt = gtsam.LevenbergMarquardtOptimizer(graph, init, lm_params(cfg))
        res = opt.optimize()
        return res, opt.iterations()

    return run_with_stack(fn, big, cfg.stack_bytes)


def _fix_graph(pb: GraphProblem, sigmas: np.ndarray, kernel: str | None, keep: np.ndarray | None = None):
    g = gtsam.NonlinearFactorGraph()
    match = pb.obs.match_xyyaw
    for k, i in enumerate(pb.fix_frames):
        if keep is None or keep[k]:
            g.add(fix_factor(int(i), match[i], float(sigmas[k]), kernel, pb.config.graph))
    return g


def solve_batch(
    pb: GraphProblem, init_poses: np.ndarray
) -> tuple[np.ndarray, gtsam.NonlinearFactorGraph, gtsam.Values, dict[str, Any]]:
    """Batch solution of frames f0.. (M, 3) from ``init_poses`` (M, 3); the graph, the GTSAM values, diagnostics."""
    obs, cfg, pol = pb.obs, pb.config.graph, pb.policy
    n_var = len(obs) - pb.f0
    big = n_var >= cfg.big_stack_min_frames
    info: dict[str, Any] = {}
    t0 = time.perf_counter()
    base = odometry_graph(obs.odom_xyyaw, pb.q, pb.f0, obs.match_xyyaw[pb.f0], cfg)
    n_known = base.size()
    sig = pb.fix_sigma[pb.fix_frames]
    values = values_from(init_poses, pb.f0)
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
            lm = lm_params(cfg)
            p = gtsam.GncLMParams(lm)
            p.setLossType(gtsam.GncLossType.TLS)
            p.setKnownInliers(list(range(n_known)))
            opt = gtsam.GncLMOptimizer(graph, values, p)
            opt.setInlierCostThresholdsAtProbability(cfg.gnc_inlier_probability)
            return opt.optimize(), np.asarray(opt.getWeights())

        result, w = run_with_stack(gnc, big, cfg.stack_bytes)
        fix_w = w[n_known:]
        info["gnc_outliers"] = int(np.sum(fix_w < 0.5))
    elif pol.weighting == "mixture":
        # Generalised EM: M-step = LM with sigma / sqrt(w); E-step = responsibilities at the new solution.
        assert obs.probability is not None
        p_fix = np.clip(obs.probability[pb.fix_frames], cfg.soft_min_probability, 1.0)
        graph = full(pol.kernel, sig)  # sigma / p start (inflation)
        result, it = solve_lm(graph, values, cfg, big)
        iters += it
        w = np.ones(len(sig))
        match_xy = obs.match_xyyaw[pb.fix_frames, :2]
        n_em = 0
        for _ in range(cfg.mixture_iterations):
            n_em += 1
            pos = extract_poses(result, n_var)[pb.fix_frames - pb.f0, :2]
            r2 = np.sum((pos - match_xy) ** 2, axis=1)
            w_new = responsibility(r2, p_fix, np.full(len(r2), pb.sigma_m**2), cfg.mixture_outlier_sigma_m**2)
            change = float(np.max(np.abs(w_new - w))) if len(w) else 0.0
            w = w_new
            graph = full(pol.kernel, pb.sigma_m / np.sqrt(np.maximum(w, 1e-8)))
            result, it = solve_lm(graph, result, cfg, big)
            iters += it
            if change < cfg.mixture_tol:
                break
        info["em_iterations"] = n_em
        info["mean_inlier_weight"] = float(w.mean()) if len(w) else float("nan")
    else:
        kernel = pol.kernel
        if kernel in REDESCENDING:
            # Redescending kernels lock in wrong decisions far from the answer: pre-solve with Cauchy.
            result, it = solve_lm(full("cauchy"), values, cfg, big)
            iters += it
            values = result
        graph = full(kernel)
        result, it = solve_lm(graph, values, cfg, big)
        iters += it
    info["solve_s"] = time.perf_counter() - t0
    info["iterations"] = iters
    info["graph_error"] = float(graph.error(result))
    return extract_poses(result, n_var), graph, result, info


def batch_sigma(pb: GraphProblem, graph: gtsam.NonlinearFactorGraph, result: gtsam.Values, n_var: int) -> np.ndarray:
    """Position sigma of frames f0.. (M,), metres, from the marginals (sampled or full, see the module)."""
    cfg = pb.config.graph
    if cfg.position_sigma == "full" or n_var <= cfg.sigma_samples:
        idx = np.arange(n_var)
    else:
        idx = np.unique(np.linspace(0, n_var - 1, cfg.sigma_samples).round().astype(int))

    def fn() -> np.ndarray:
        marg = gtsam.Marginals(graph, result)
        return np.array([position_sigma(marg.marginalCovariance(X(pb.f0 + int(k)))) for k in idx])

    vals = run_with_stack(fn, n_var >= cfg.big_stack_min_frames, cfg.stack_bytes)
    return np.interp(np.arange(n_var), idx, vals)
