"""``topo+graph``: the topometric filter decides *where on the route* the robot is; the factor graph, fed only the
filter's confident positions as fixes, gives the 2-D pose, heading and covariance between and around them.

The filter (:mod:`vprfuse.fusion.core.topo`) runs in the requested mode (forward filter for ``causal``,
forward-backward for ``smooth``); frames whose belief holds at least ``fix_confidence`` of its mass within one
tolerance of the estimate become fixes at the reference pose of the estimated arc length, at most one per
``fix_spacing_m`` of odometry (the filter's estimates are correlated along the route, so one fix per tolerance is
about one independent look), with the usual fix sigma and the policy's kernel. The graph then solves exactly as
for any other policy (:func:`vprfuse.fusion.core.graph.solve_problem`), including the causal start of smoothing.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.graph import solve_problem
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy
from vprfuse.fusion.core.problem import not_localized, problem_from_fixes
from vprfuse.fusion.core.topo import pose_at, run_topo, topo_probability

__all__ = ["localize_topo_graph", "topo_fix_frames"]


def topo_fix_frames(confidence: np.ndarray, odometer_m: np.ndarray, min_confidence: float, spacing_m: float):
    """Frames (ascending) whose confidence reaches ``min_confidence``, at most one (the first) per ``spacing_m`` of
    odometry."""
    ok = np.flatnonzero(confidence >= min_confidence)
    if len(ok) == 0:
        return ok
    _, first = np.unique(np.floor(odometer_m[ok] / spacing_m), return_index=True)
    return ok[np.sort(first)]


def localize_topo_graph(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    """Localize with ``topo+graph`` (see the module docstring).

    Returns
    -------
    Estimate
        As the graph back end's, on the original observations; ``info`` adds ``topo_fixes`` (frames used) and the
        filter's timings under ``topo``.
    """
    t0 = time.perf_counter()
    cfg = config.topo
    res = run_topo(obs, topo_probability(obs, policy), mode, cfg)
    poses, _ = pose_at(obs, res.s_m)
    spacing = cfg.fix_spacing_m if cfg.fix_spacing_m is not None else obs.tolerance_m
    fixes = topo_fix_frames(res.confidence, obs.odometer_m, cfg.fix_confidence, spacing)
    topo_info = {k: v for k, v in res.info.items() if k.endswith("_s") or k in ("cell_m", "n_cells")}
    if len(fixes) == 0:
        est = not_localized(obs, policy.name, mode, {"topo": topo_info, "total_s": time.perf_counter() - t0})
        return est
    # The graph reads a fix of frame i at obs.match_xyyaw[i]: here the filter's own pose of frame i.
    fix_obs = replace(
        obs, ref_xyyaw=poses, match_index=np.arange(len(obs)), verdicts={}, candidates=None, probability=None
    )
    graph_policy = replace(policy, backend="graph", gate=None, weighting="none")
    sigma = np.full(len(obs), config.fix_sigma(obs))
    pb = problem_from_fixes(fix_obs, graph_policy, config, fixes, sigma)
    est = solve_problem(pb, mode, t0)
    est.info["topo"] = topo_info
    est.info["topo_fixes"] = fixes
    est.policy = policy.name
    return est
