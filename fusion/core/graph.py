"""The factor-graph back end: wheel odometry plus the VPR fixes a policy selects, in GTSAM, batch or causal.

The graph (:mod:`vprfuse.fusion.core.factors`) holds one ``Pose2`` per query frame from the anchor (the first
trusted fix) on: odometry between-factors, one fix factor per used frame, a weak heading prior on the anchor.
Frames before the anchor are not localized (``localized`` False, NaN pose).

* ``smooth`` (:mod:`~vprfuse.fusion.core.batch`): Levenberg-Marquardt (or GNC) over the whole log. Logs longer
  than ``warm_start_min_frames`` start from a causal pass instead of dead reckoning, which on long logs lies outside
  the basin of the right minimum; that pass uses a Cauchy kernel on the fixes whatever the policy, so false accepts
  do not spoil the start.
* ``causal`` (:mod:`~vprfuse.fusion.core.causal`): the estimate at frame k uses data up to k only.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from vprfuse.fusion.core import se2
from vprfuse.fusion.core.batch import batch_sigma, solve_batch
from vprfuse.fusion.core.causal import solve_causal
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy
from vprfuse.fusion.core.problem import GraphProblem, build_problem, dead_reckoning, not_localized

__all__ = ["localize_graph"]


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
        ``anchor_frame``, timings (s) and solver diagnostics.
    """
    t_start = time.perf_counter()
    pb = build_problem(obs, policy, config)
    if pb is None:
        return not_localized(obs, policy.name, mode, {"total_s": time.perf_counter() - t_start})
    n = len(obs)
    want_sigma = config.graph.position_sigma != "none"
    info: dict[str, Any] = {"n_fixes": int(len(pb.fix_frames)), "anchor_frame": pb.f0, "odom_noise": pb.odom_noise}
    xyyaw = np.full((n, 3), np.nan)
    sigma = np.full(n, np.nan)
    if mode == "causal":
        est, sig, cinfo = solve_causal(pb, policy.kernel, want_sigma)
        xyyaw[pb.f0 :], sigma[pb.f0 :] = est[pb.f0 :], sig[pb.f0 :]
        info.update(cinfo)
    else:
        n_var = n - pb.f0
        init = config.graph.init
        if init == "auto":
            init = "forward" if n_var > config.graph.warm_start_min_frames else "dead_reckoning"
        t0 = time.perf_counter()
        init_poses = _forward_start(pb) if init == "forward" else dead_reckoning(pb)
        info["init"] = init
        info["init_s"] = time.perf_counter() - t0
        est, graph, result, sinfo = solve_batch(pb, init_poses)
        info.update(sinfo)
        xyyaw[pb.f0 :] = est
        if want_sigma:
            t0 = time.perf_counter()
            sigma[pb.f0 :] = batch_sigma(pb, graph, result, n_var)
            info["sigma_s"] = time.perf_counter() - t0
    xyyaw[:, 2] = se2.wrap_angle(xyyaw[:, 2])
    localized = np.zeros(n, dtype=bool)
    localized[pb.f0 :] = True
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


def _forward_start(pb: GraphProblem) -> np.ndarray:
    """A cheap causal pass as the batch solver's initial guess, frames f0.. (M, 3).

    A Cauchy kernel whatever the policy: a Gaussian forward pass is yanked tens of metres by each false accept, a
    worse start than dead reckoning. One fix per ``warm_start_fix_spacing_m`` of odometry is enough to find the
    basin.
    """
    pol, obs = pb.policy, pb.obs
    weighting = "inflate" if pol.weighting == "mixture" else pol.weighting
    fwd_pol = replace(pol, solver="lm", kernel="cauchy", weighting=weighting)
    odo = obs.odometer_m[pb.fix_frames]
    spacing = max(pb.config.graph.warm_start_fix_spacing_m, 1e-9)
    _, first = np.unique(np.floor(odo / spacing), return_index=True)
    fwd_pb = replace(pb, policy=fwd_pol, fix_frames=pb.fix_frames[np.union1d(first, [0])])
    return solve_causal(fwd_pb, "cauchy", False)[0][pb.f0 :]
