"""``topo+graph``: the topometric filter decides *where on the route* the robot is; the factor graph, fed only the
filter's confident positions as fixes, gives the 2-D pose, heading and covariance between and around them.

The filter (:mod:`vprfuse.fusion.core.topo`) runs in the requested mode (forward filter for ``causal``,
forward-backward for ``smooth``); frames whose belief holds at least ``fix_confidence`` of its mass within one
tolerance of the estimate become fixes at the reference pose of the estimated arc length, at most one per
``fix_spacing_m`` of odometry (the filter's estimates are correlated along the route, so one fix per tolerance is
about one independent look), with the usual fix sigma and the policy's kernel. The graph then solves exactly as
for any other policy (:func:`vprfuse.fusion.core.graph.solve_problem`), including the causal start of smoothing.

A graph trusts its odometry: after a kidnap (or a long gap) the filter's fixes jump where the odometry did not, and a
robust kernel rejects every later fix. So the fixes are cut into segments wherever a fix lies more than
``max(5 tolerance, 10 % of the odometry)`` from the previous fix composed with the odometry between them, and each
segment is its own graph (anchored at its first fix). The cut uses the two fixes only, so it is causal in causal
mode.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.graph import solve_problem
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy
from vprfuse.fusion.core.problem import first_per_spacing, fixes_outside_bound, not_localized, problem_from_fixes
from vprfuse.fusion.core.topo import pose_at, run_topo

__all__ = ["localize_topo_graph", "segment_starts", "topo_fix_frames"]


def topo_fix_frames(confidence: np.ndarray, odometer_m: np.ndarray, min_confidence: float, spacing_m: float):
    """Frames (ascending) whose confidence reaches ``min_confidence``, at most one (the first) per ``spacing_m`` of
    odometry."""
    return first_per_spacing(np.flatnonzero(confidence >= min_confidence), odometer_m, spacing_m)


def segment_starts(fixes: np.ndarray, poses: np.ndarray, odom_xyyaw: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Positions in ``fixes`` where a new graph segment starts (0 first): where a fix's pose (``poses``, (N, 3)) lies
    more than ``max(5 tolerance, 10 % of the odometry since)`` from the previous fix's pose composed with the
    odometry between them."""
    from vprfuse.fusion.core import se2

    a, b = fixes[:-1], fixes[1:]
    step = se2.between(odom_xyyaw[a], odom_xyyaw[b])
    pred = se2.compose(poses[a], step)
    miss = np.hypot(*(pred[:, :2] - poses[b, :2]).T)
    odo = np.hypot(step[:, 0], step[:, 1])
    return np.concatenate([[0], np.flatnonzero(miss > np.maximum(5.0 * tolerance_m, 0.1 * odo)) + 1])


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
    res = run_topo(obs, policy.probability(obs), mode, cfg, verified=policy.verified(obs))
    poses, _ = pose_at(obs, res.s_m)
    spacing = cfg.fix_spacing_m if cfg.fix_spacing_m is not None else obs.tolerance_m
    fixes = topo_fix_frames(res.confidence, obs.odometer_m, cfg.fix_confidence, spacing)
    topo_info = {k: v for k, v in res.info.items() if k.endswith("_s") or k in ("cell_m", "n_cells")}
    if len(fixes) == 0:
        return not_localized(obs, policy.name, mode, {"topo": topo_info, "total_s": time.perf_counter() - t0})
    # The graph reads a fix of frame i at obs.match_xyyaw[i]: here the filter's own pose of frame i.
    fix_obs = replace(
        obs, ref_xyyaw=poses, match_index=np.arange(len(obs)), verdicts={}, candidates=None, probability=None
    )
    graph_policy = replace(policy, backend="graph", gate=None, weighting="none")
    sigma = np.full(len(obs), config.fix_sigma(obs))
    cuts = segment_starts(fixes, poses, obs.odom_xyyaw, obs.tolerance_m)
    bounds = [int(fixes[c]) for c in cuts] + [len(obs)]
    parts = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        seg = fix_obs.subset(slice(a, b))
        seg_fixes = fixes[(fixes >= a) & (fixes < b)] - a
        pb = problem_from_fixes(seg, graph_policy, config, seg_fixes, sigma[a:b])
        parts.append(solve_problem(pb, mode))
    est = _stitch(obs, parts, bounds, policy.name, mode)
    est.info.update(topo=topo_info, topo_fixes=fixes, segments=len(parts), total_s=time.perf_counter() - t0)
    est.info["fixes_outside_bound"] = fixes_outside_bound(est.xyyaw[fixes, :2], poses[fixes, :2], config.fix_sigma(obs))
    return est


def _stitch(obs: VPRObservations, parts: list[Estimate], bounds: list[int], name: str, mode: str) -> Estimate:
    """One estimate from per-segment estimates of frames ``bounds[k]:bounds[k + 1]``."""
    n = len(obs)
    xyyaw = np.full((n, 3), np.nan)
    localized = np.zeros(n, dtype=bool)
    sigma = np.full(n, np.nan)
    info: dict = {"n_fixes": 0, "anchor_frame": bounds[0], "segment_info": []}
    for est, a, b in zip(parts, bounds[:-1], bounds[1:], strict=True):
        xyyaw[a:b], localized[a:b] = est.xyyaw, est.localized
        if est.position_sigma_m is not None:
            sigma[a:b] = est.position_sigma_m
        info["n_fixes"] += int(est.info.get("n_fixes", 0))
        events = est.info.pop("solver_events", [])
        if events:
            info.setdefault("solver_events", []).extend(events)
        info["segment_info"].append({k: v for k, v in est.info.items() if not isinstance(v, np.ndarray)})
    if len(parts) == 1:
        info.update(info["segment_info"][0])
    elif "odometry_bias" in info["segment_info"][-1]:  # the newest estimate, as a single graph reports it
        info["odometry_bias"] = info["segment_info"][-1]["odometry_bias"]
    return Estimate(obs.times_s.copy(), xyyaw, localized, sigma, None, name, mode, info)
