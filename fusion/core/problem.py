"""The factor-graph problem both modes solve: which fixes, their sigmas, the anchor and the odometry noise."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vprfuse.fusion.core import se2
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.noise import cumulative_covariance, step_covariance
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy

__all__ = [
    "GraphProblem",
    "build_problem",
    "dead_reckoning",
    "first_per_spacing",
    "fixes_outside_bound",
    "not_localized",
    "problem_from_fixes",
    "responsibility",
]


@dataclass
class GraphProblem:
    """One query's graph: the used fixes from the anchor on, their sigmas and the odometry step covariances.

    Attributes
    ----------
    fix_frames : ndarray of int, shape (M,)
        Frames >= ``f0`` whose fix is in the graph, ascending, starting with ``f0``.
    fix_sigma : ndarray, shape (N,)
        Per-frame fix sigma before any EM reweighting, metres.
    f0 : int
        The anchor frame (first trusted fix); earlier frames are not localized.
    q, cum : ndarray, shape (N, 3, 3)
        Per-step odometry covariance and its running sum in the odometry frame.
    sigma_m : float
        The nominal fix sigma, metres.
    odom_noise : str
        Where ``q`` came from (``"model"`` or ``"covariance:<mode>"``).
    """

    obs: VPRObservations
    policy: Policy
    config: LocalizerConfig
    fix_frames: np.ndarray
    fix_sigma: np.ndarray
    f0: int
    q: np.ndarray
    cum: np.ndarray
    sigma_m: float
    odom_noise: str = "model"

    @property
    def estimates_bias(self) -> bool:
        """Whether the odometry bias is a state (``GraphConfig.odometry_bias``, else the policy's own choice); its
        keys are ``B(k)`` for ``k`` in ``fix_frames``, each the bias of the steps up to the next fix frame."""
        flag = self.config.graph.odometry_bias
        return self.policy.odometry_bias if flag is None else flag


def build_problem(obs: VPRObservations, policy: Policy, config: LocalizerConfig) -> GraphProblem | None:
    """The problem of ``policy`` on ``obs``; ``None`` when no fix can anchor the trajectory."""
    mask = policy.fix_mask(obs)
    anchor = np.flatnonzero(policy.anchor_mask(obs))
    sigma_m = config.fix_sigma(obs)
    if len(anchor) == 0:
        return None
    f0 = int(anchor[0])
    fixes = np.flatnonzero(mask)  # problem_from_fixes keeps those from f0 on
    sigma = policy.fix_sigma_m(obs, sigma_m, config.graph.soft_min_probability)
    return problem_from_fixes(obs, policy, config, fixes, sigma, f0)


def problem_from_fixes(
    obs: VPRObservations,
    policy: Policy,
    config: LocalizerConfig,
    fix_frames: np.ndarray,
    fix_sigma: np.ndarray,
    f0: int | None = None,
) -> GraphProblem:
    """The problem with the fixes given (frames ascending, at ``obs.match_xyyaw``; ``fix_sigma`` (N,) metres),
    anchored at ``f0`` (default the first fix)."""
    fixes = np.asarray(fix_frames, dtype=np.int64)
    f0 = int(fixes[0]) if f0 is None else int(f0)
    q, source = step_covariance(obs.odom_xyyaw, obs.odom_covariance, config.odometry)
    return GraphProblem(
        obs=obs,
        policy=policy,
        config=config,
        fix_frames=fixes[fixes >= f0],
        fix_sigma=np.asarray(fix_sigma, dtype=np.float64),
        f0=f0,
        q=q,
        cum=cumulative_covariance(obs.odom_xyyaw, q),
        sigma_m=config.fix_sigma(obs),
        odom_noise=source,
    )


def first_per_spacing(frames: np.ndarray, odometer_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """``frames`` (ascending) thinned to the first in each ``spacing_m`` of odometry; ``odometer_m`` (N,) m."""
    if len(frames) == 0:
        return frames
    _, first = np.unique(np.floor(odometer_m[frames] / spacing_m), return_index=True)
    return frames[np.sort(first)]  # the odometer never decreases, so the first frame is always kept


def not_localized(obs: VPRObservations, policy: str, mode: str, info: dict[str, Any]) -> Estimate:
    """An estimate with no localized frame (nothing anchored the trajectory)."""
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


#: The bound of :func:`fixes_outside_bound`: the fix noise's 99 % region.
FIX_BOUND_PROBABILITY = 0.99


def fixes_outside_bound(est_xy: np.ndarray, fix_xy: np.ndarray, sigma_m: float) -> float:
    """Share of the fixes farther from the estimate than the 99 % region of their nominal noise N(0, sigma^2 I).

    A check of the fix model at the solution that needs no ground truth: where the fixes fit it, about 1 % or less
    lie outside (fewer where the estimate follows them); a Gaussian policy far above that is fitting a model its
    data reject, and its least-squares answer, smoothed or causal, need not be close in metres.

    Parameters
    ----------
    est_xy, fix_xy : ndarray, shape (F, 2)
        Estimated positions of the fix frames and the fixes, metres.
    sigma_m : float
        The nominal fix sigma, metres.

    Returns
    -------
    float
        In [0, 1]; NaN without fixes.
    """
    if len(fix_xy) == 0:
        return float("nan")
    r2 = np.sum((np.asarray(est_xy) - np.asarray(fix_xy)) ** 2, axis=1) / sigma_m**2
    bound = -2.0 * np.log(1.0 - FIX_BOUND_PROBABILITY)  # chi-square quantile, 2 degrees of freedom
    return float(np.mean(r2 > bound))


def dead_reckoning(pb: GraphProblem) -> np.ndarray:
    """Odometry re-expressed in the map frame, anchored at the first fix's reference pose, frames f0.. (M, 3)."""
    odom = pb.obs.odom_xyyaw
    return se2.compose(pb.obs.match_xyyaw[pb.f0], se2.between(odom[pb.f0], odom[pb.f0 :]))


def responsibility(r2: np.ndarray, p: np.ndarray, sigma_in2: np.ndarray, sigma_out2: float) -> np.ndarray:
    """Posterior inlier probability of a 2-D residual under p N(0, s_in^2 I) + (1 - p) N(0, s_out^2 I)."""
    log_in = np.log(np.maximum(p, 1e-12)) - np.log(sigma_in2) - 0.5 * r2 / sigma_in2
    log_out = np.log(np.maximum(1 - p, 1e-12)) - np.log(sigma_out2) - 0.5 * r2 / sigma_out2
    return 1.0 / (1.0 + np.exp(np.clip(log_out - log_in, -700, 700)))
