"""History-of-Queries as a factor graph: the paper's HoQ is "anchor on the best verified fix, propagate odometry".

At decision frame j the sub-graph holds the best verified fix b of the history window (the accepted frame of least
match distance) and the odometry chain b..j. In 1-D along the route's arc length (:func:`hoq_along_track`) its MAP
is exactly the paper's answer (:func:`vprfuse.fusion.core.hoq.hoq_reference`); in 2-D (the ``hoq`` policy) it is
the matched reference pose composed with the odometry since, with a propagated covariance.
"""

from __future__ import annotations

import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import S, X
from scipy.spatial import cKDTree

from vprfuse.fusion.core import se2
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.factors import covariance_model, position_sigma, values_from
from vprfuse.fusion.core.hoq import first_decision_index, hoq_best_in_window, hoq_windows
from vprfuse.fusion.core.noise import cumulative_covariance, relative_covariance, step_covariance
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy

__all__ = ["hoq_along_track", "hoq_best_fix", "hoq_subgraph", "localize_hoq_graph"]


def hoq_best_fix(
    odometer_m: np.ndarray,
    match_distance: np.ndarray,
    accepted: np.ndarray,
    history_m: float = 1.5,
    start_m: float = 10.0,
) -> np.ndarray:
    """Frame of the best verified fix in each frame's HoQ history, shape (N,) int, -1 where none.

    Window and choice as docs/paper.md §6.4–6.6: the window of decision frame j is frames s..j inclusive, ``s`` from
    :func:`~vprfuse.fusion.core.hoq.hoq_windows`;
    b = the accepted frame of least match distance in it (first on ties). Frames
    before the first decision index (§6.3) get -1.
    """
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
    obs: VPRObservations, j: int, b: int, config: LocalizerConfig = LocalizerConfig()
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The 2-D HoQ sub-graph of decision frame ``j`` with best verified fix ``b`` (b <= j).

    ``PriorFactorPose2`` on ``X(b)`` at the matched reference pose (sigmas fix sigma, fix sigma,
    ``config.graph.fix_yaw_sigma_rad``) and the odometry chain ``X(b) .. X(j)``. The ``hoq`` policy returns its MAP at
    ``X(j)`` in
    closed form (a tree with one full-pose prior: the composition), which this graph lets a test check.
    """
    sig = config.fix_sigma(obs)
    q, _ = step_covariance(obs.odom_xyyaw, obs.odom_covariance, config.odometry)
    g = gtsam.NonlinearFactorGraph()
    model = gtsam.noiseModel.Diagonal.Sigmas(np.array([sig, sig, config.graph.fix_yaw_sigma_rad]))
    g.add(gtsam.PriorFactorPose2(X(b), gtsam.Pose2(*obs.match_xyyaw[b]), model))
    odom = obs.odom_xyyaw
    for i in range(b + 1, j + 1):
        step = gtsam.Pose2(*se2.between(odom[i - 1], odom[i]))
        g.add(gtsam.BetweenFactorPose2(X(i - 1), X(i), step, covariance_model(q[i])))
    init = se2.compose(obs.match_xyyaw[b], se2.between(odom[b], odom[b : j + 1]))
    return g, values_from(init, b)


def localize_hoq_graph(obs: VPRObservations, policy: Policy, config: LocalizerConfig = LocalizerConfig()) -> Estimate:
    """The ``hoq`` policy in 2-D: per frame, the MAP of :func:`hoq_subgraph` (closed form), causal by construction.

    Where 2-D differs from the 1-D reference: the estimate follows the odometry *geometry* from the reference pose
    of the best fix, not the route's arc length, so (i) the direction of travel comes from that reference pose's
    yaw (a query driving the route backwards goes the wrong way, where 1-D always advances along the route), (ii)
    the reference's lateral position is kept and odometry heading error adds lateral offset (1-D projects onto the
    route), and (iii) on curves the chord and the arc differ. ``ref_index`` is the reference frame nearest to the
    estimated position (Euclidean), which on a straight route equals the 1-D answer.
    """
    t0 = time.perf_counter()
    mask = policy.fix_mask(obs)
    n = len(obs)
    best = hoq_best_fix(obs.odometer_m, obs.match_distance, mask, config.hoq.history_m, config.hoq.start_m)
    loc = best >= 0
    xyyaw = np.full((n, 3), np.nan)
    sigma = np.full(n, np.nan)
    ref_index = np.full(n, -1, dtype=np.int64)
    if loc.any():
        j = np.flatnonzero(loc)
        b = best[j]
        odom = obs.odom_xyyaw
        t_bj = se2.between(odom[b], odom[j])
        xyyaw[j] = se2.compose(obs.match_xyyaw[b], t_bj)
        sig = config.fix_sigma(obs)
        p_b = np.diag([sig**2, sig**2, config.graph.fix_yaw_sigma_rad**2])
        q, _ = step_covariance(odom, obs.odom_covariance, config.odometry)
        cum = cumulative_covariance(odom, q)
        cov = se2.transform_covariance(se2.adjoint(se2.inverse(t_bj)), p_b) + relative_covariance(odom, cum, b, j)
        sigma[j] = position_sigma(cov)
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
