"""The factor-graph back end: wheel odometry plus the VPR fixes a policy selects, in GTSAM, batch or causal.

The graph (:mod:`vprfuse.fusion.core.factors`) holds one ``Pose2`` per query frame from the anchor (the first
trusted fix) on: odometry between-factors, one fix factor per used frame, a weak heading prior on the anchor.
Frames before the anchor are not localized (``localized`` False, NaN pose); smooth mode can give them the anchor's
posterior carried back along the odometry (``GraphConfig.backfill``, :func:`back_from_anchor`).

* ``smooth`` (:mod:`~vprfuse.fusion.core.batch`): Levenberg-Marquardt (or GNC) over the whole log, started from the
  policy's own causal solution: from dead reckoning LM can converge to a wrong minimum hundreds of metres off on a
  long drifting log, even with perfect fixes (docs/libraries.md §2.4). A start with a lower initial cost is no
  guide: on the Nordland route dead reckoning often starts lower than the causal pass and ends in a far worse
  minimum. The solve keeps the better of its start and its solution, so smoothing is never worse, by the policy's
  own objective, than the causal pass it started from. ``init="auto"`` also solves from dead reckoning and keeps
  the lower final cost.
* ``causal`` (:mod:`~vprfuse.fusion.core.causal`): the estimate at frame k uses data up to k only.

Solver failures are recovered where they happen (see both modules) and listed in ``info["solver_events"]``.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from vprfuse.errors import SolverError
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.batch import batch_sigma, solve_batch
from vprfuse.fusion.core.causal import solve_causal
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.factors import log, position_sigma
from vprfuse.fusion.core.noise import relative_covariance
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy
from vprfuse.fusion.core.problem import (
    GraphProblem,
    build_problem,
    dead_reckoning,
    first_per_spacing,
    fixes_outside_bound,
    not_localized,
)

__all__ = ["back_from_anchor", "consistent_fixes", "localize_graph", "solve_problem"]


def localize_graph(
    obs: VPRObservations, policy: Policy, mode: str = "smooth", config: LocalizerConfig = LocalizerConfig()
) -> Estimate:
    """Localize one query traverse with the factor graph under a policy whose ``backend`` is ``"graph"``.

    Parameters
    ----------
    obs : VPRObservations
        Odometry, VPR matches and the monitors' verdicts/probability for N query frames.
    policy : Policy
    mode : {"smooth", "causal"}
        Batch over the whole log, or estimates that use data up to each frame only (a mode ``policy.modes`` has).
    config : LocalizerConfig

    Returns
    -------
    Estimate
        ``xyyaw`` (N, 3) in the map frame, NaN and ``localized`` False before the anchor or everywhere when no fix
        is accepted; ``position_sigma_m`` (N,) metres (NaN where not computed); ``info`` with ``n_fixes``,
        ``anchor_frame``, timings (s), solver diagnostics (smooth: ``init``, ``start_costs``, ``iterations``,
        ``converged``, ``objective``, ``start_cost``, ``final_cost``, ``kept``), ``fixes_outside_bound`` (the fix
        model's check, :func:`~vprfuse.fusion.core.problem.fixes_outside_bound`) and ``solver_events``.

    Raises
    ------
    SolverError
        The solve failed after every recovery step.
    """
    t_start = time.perf_counter()
    pb = build_problem(obs, policy, config)
    if pb is None:
        return not_localized(obs, policy.name, mode, {"total_s": time.perf_counter() - t_start})
    return solve_problem(pb, mode, t_start)


def solve_problem(pb: GraphProblem, mode: str, t_start: float | None = None) -> Estimate:
    """Solve a built :class:`~vprfuse.fusion.core.problem.GraphProblem` in ``mode`` (see :func:`localize_graph`)."""
    t_start = time.perf_counter() if t_start is None else t_start
    obs, policy, config = pb.obs, pb.policy, pb.config
    n = len(obs)
    want_sigma = config.graph.position_sigma != "none"
    events: list[dict[str, Any]] = []
    info: dict[str, Any] = {"n_fixes": int(len(pb.fix_frames)), "anchor_frame": pb.f0, "odom_noise": pb.odom_noise}
    xyyaw = np.full((n, 3), np.nan)
    sigma = np.full(n, np.nan)
    if mode == "causal":
        est, sig, cinfo = solve_causal(pb, policy.kernel, want_sigma)
        events += cinfo.pop("solver_events", [])
        xyyaw[pb.f0 :], sigma[pb.f0 :] = est[pb.f0 :], sig[pb.f0 :]
        info.update(cinfo)
        first_localized = pb.f0
    else:
        if policy.chi2:
            t0 = time.perf_counter()
            pb, kept = consistent_fixes(pb, events)
            info.update(kept, n_fixes=int(len(pb.fix_frames)), anchor_frame=pb.f0)
            info["chi2_s"] = time.perf_counter() - t0
        n_var = n - pb.f0
        est, graph, result, sinfo = _solve_smooth(pb, events, info)
        info["init_s"] = sinfo.pop("init_s")
        info.update(sinfo)
        xyyaw[pb.f0 :] = est
        anchor_cov = None
        first_localized = pb.f0
        if want_sigma:
            t0 = time.perf_counter()
            sigma[pb.f0 :], anchor_cov = batch_sigma(pb, graph, result, n_var, events)
            info["sigma_s"] = time.perf_counter() - t0
        if config.graph.backfill and pb.f0 > 0:
            xyyaw[: pb.f0], sigma[: pb.f0] = back_from_anchor(pb, xyyaw[pb.f0], anchor_cov)
            info["backfilled_frames"] = pb.f0
            first_localized = 0
    if events:
        info["solver_events"] = events
    xyyaw[:, 2] = se2.wrap_angle(xyyaw[:, 2])
    ff = pb.fix_frames
    if mode == "causal" and policy.chi2:
        ff = np.setdiff1d(ff, info["chi2_rejected_frames"])  # the fixes it used
    info["fixes_outside_bound"] = fixes_outside_bound(xyyaw[ff, :2], obs.match_xyyaw[ff, :2], pb.sigma_m)
    localized = np.zeros(n, dtype=bool)
    localized[first_localized:] = True
    info["total_s"] = time.perf_counter() - t_start
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=xyyaw,
        localized=localized,
        position_sigma_m=sigma,
        ref_index=None,
        policy=policy.name,
        mode=mode,
        info=info,
    )


def _solve_smooth(
    pb: GraphProblem, events: list[dict[str, Any]], info: dict[str, Any]
) -> tuple[np.ndarray, Any, Any, dict[str, Any]]:
    """The batch solve of ``pb`` from its start(s) (``GraphConfig.init``), the lowest final cost kept: poses of
    frames f0.. (M, 3), the graph, the GTSAM values and the solver's diagnostics (with ``init`` and ``init_s``)."""
    t0 = time.perf_counter()
    starts, bias = _smooth_starts(pb, events)
    init_s = time.perf_counter() - t0
    # one odometry model for every start (the causal pass's bias, where estimated), so their costs compare
    solved = {
        k: solve_batch(pb, poses, events, warm=k != "dead_reckoning", init_bias=bias) for k, poses in starts.items()
    }
    if pb.estimates_bias:
        info["odometry_bias_from"] = "causal pass" if bias is not None else "none (no causal start)"
    if len(solved) > 1:
        info["final_costs"] = {k: r[3]["final_cost"] for k, r in solved.items()}
    init = min(solved, key=lambda k: _finite(solved[k][3]["final_cost"]))
    est, graph, result, sinfo = solved[init]
    return est, graph, result, {"init": init, "init_s": init_s, **sinfo}


def consistent_fixes(pb: GraphProblem, events: list[dict[str, Any]]) -> tuple[GraphProblem, dict[str, Any]]:
    """``pb`` with only the fixes that agree with the robust trajectory, for a ``chi2`` policy in smooth mode.

    The trajectory is the smooth solution of the same fixes under a Cauchy kernel; a fix stays where its whitened
    squared residual there is within ``GraphConfig.chi2_threshold``. The anchor moves to the first fix kept. Where
    the test would reject more than half the fixes (``chi2_breakdown``), none is dropped and the problem is solved as
    without the test: a robust solution is only a reference while most of its data agree with it.

    Returns
    -------
    GraphProblem, dict
        The problem; ``chi2_rejected`` (count) and ``chi2_threshold``.
    """
    cfg = pb.config.graph
    robust = replace(pb, policy=replace(pb.policy, kernel="cauchy", chi2=False))
    poses = _solve_smooth(robust, events, {})[0]
    ff = pb.fix_frames
    r2 = np.sum((poses[ff - pb.f0, :2] - pb.obs.match_xyyaw[ff, :2]) ** 2, axis=1) / pb.fix_sigma[ff] ** 2
    keep = r2 <= cfg.chi2_threshold
    if 2 * np.sum(~keep) > len(keep):
        # past the kernel's breakdown point: most fixes disagree with the robust solution, which is then no
        # reference to test them against; the gate's fixes stand as they are, solved as without the test
        plain = replace(pb, policy=replace(pb.policy, chi2=False))
        return plain, {"chi2_rejected": 0, "chi2_breakdown": True, "chi2_threshold": cfg.chi2_threshold}
    kept = {"chi2_rejected": int(np.sum(~keep)), "chi2_breakdown": False, "chi2_threshold": cfg.chi2_threshold}
    return replace(pb, fix_frames=ff[keep], f0=int(ff[keep][0])), kept


def back_from_anchor(
    pb: GraphProblem, anchor_pose: np.ndarray, anchor_cov: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed poses (f0, 3) and position sigma (f0,) of the frames before the anchor ``pb.f0``.

    No fix constrains them, so their smoothing posterior is the anchor's, carried back along the odometry: pose_k =
    anchor o S_k^-1 with S_k the odometry from k to f0, covariance Ad(S_k) (anchor_cov + cov S_k) Ad(S_k)^T. Sigma is
    NaN where ``anchor_cov`` (the anchor's marginal, its own frame) is None.
    """
    odom, f0 = pb.obs.odom_xyyaw, pb.f0
    frames = np.arange(f0)
    s_k = se2.between(odom[frames], odom[f0])  # (f0, 3)
    poses = se2.compose(anchor_pose, se2.inverse(s_k))
    if anchor_cov is None:
        return poses, np.full(f0, np.nan)
    c_s = relative_covariance(odom, pb.cum, frames, np.full(f0, f0))
    cov = se2.transform_covariance(se2.adjoint(s_k), anchor_cov + c_s)
    return poses, position_sigma(cov)


def _finite(x: float) -> float:
    return x if np.isfinite(x) else np.inf


def _smooth_starts(pb: GraphProblem, events: list[dict[str, Any]]) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """The batch solver's start(s) by name (see ``GraphConfig.init``), frames f0.. (M, 3) each; and, where ``pb``
    estimates the odometry bias, the causal pass's estimate per fix frame (None without a causal start: ``init``
    ``"forward"`` or ``"dead_reckoning"``, or a causal pass that failed)."""
    init = pb.config.graph.init
    starts: dict[str, np.ndarray] = {}
    bias = None
    if init in ("auto", "causal"):
        try:
            starts["causal"], bias = _causal_start(pb, events)
        except SolverError as exc:
            events.append({"stage": "causal start", "error": str(exc), "action": "started from dead reckoning"})
            log.warning("vprfuse: causal start failed (%s); started from dead reckoning", exc)
    if init == "forward":
        starts["forward"] = _forward_start(pb)
    if init in ("auto", "dead_reckoning") or not starts:
        starts["dead_reckoning"] = dead_reckoning(pb)
    return starts, bias


def _causal_start(pb: GraphProblem, events: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray | None]:
    """The policy's own causal solution, frames f0.. (M, 3), and its bias per fix frame (or None). A smooth-only
    policy (GNC) has none: its gate's fixes then go through a causal pass under a Cauchy kernel (a Gaussian pass is
    yanked by every false accept)."""
    pol = pb.policy
    if "causal" in pol.modes:
        cpb, kernel = pb, pol.kernel
    else:
        cpb, kernel = replace(pb, policy=replace(pol, solver="lm", kernel="cauchy")), "cauchy"
    est, _, cinfo = solve_causal(cpb, kernel, False)
    events += cinfo.get("solver_events", [])
    return est[pb.f0 :], cinfo.get("keyframe_bias")


def _forward_start(pb: GraphProblem) -> np.ndarray:
    """A cheap causal pass as the batch solver's initial guess, frames f0.. (M, 3).

    A Cauchy kernel whatever the policy: a Gaussian forward pass is yanked tens of metres by each false accept, a
    worse start than dead reckoning. One fix per ``warm_start_fix_spacing_m`` of odometry is enough to find the
    basin.
    """
    pol, obs = pb.policy, pb.obs
    weighting = "inflate" if pol.weighting == "mixture" else pol.weighting
    fwd_pol = replace(pol, solver="lm", kernel="cauchy", weighting=weighting)
    spacing = max(pb.config.graph.warm_start_fix_spacing_m, 1e-9)
    fwd_pb = replace(pb, policy=fwd_pol, fix_frames=first_per_spacing(pb.fix_frames, obs.odometer_m, spacing))
    return solve_causal(fwd_pb, "cauchy", False)[0][pb.f0 :]
