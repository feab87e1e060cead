"""GTSAM factors of the localization graph, and the small helpers that build and solve it.

One ``Pose2`` ``X(i)`` per query frame:

* ``BetweenFactorPose2`` between consecutive wheel-odometry poses, ``Pose2(odom[i-1]).between(Pose2(odom[i]))``,
  with the step covariance of :func:`vprfuse.fusion.core.noise.step_covariance`;
* one VPR fix per used frame at the matched reference pose: ``PoseTranslationPrior2D`` (position only, default) or
  ``PriorFactorPose2``, optionally under an M-estimator;
* a weak ``PriorFactorPose2`` on the anchor frame (the first accepted fix) at the matched reference pose, whose yaw
  gives the initial heading: it only fixes the heading gauge until two fixes constrain it, and assumes the query
  drives the route in the reference's direction.
"""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from vprfuse.fusion.core import se2
from vprfuse.fusion.core.config import GraphConfig
from vprfuse.fusion.core.policies import DEFAULT_KERNEL_PARAMS

__all__ = [
    "SOLVER_EXCEPTIONS",
    "anchor_factor",
    "covariance_model",
    "extract_poses",
    "fix_factor",
    "kernel_model",
    "lm_params",
    "odometry_graph",
    "position_sigma",
    "record_solver_event",
    "regularising_prior",
    "run_with_stack",
    "solver_message",
    "values_from",
]

T = TypeVar("T")

#: What GTSAM's Python bindings raise when a solve fails: ``IndeterminantLinearSystemException`` and the other C++
#: exceptions arrive as RuntimeError, bad arguments (e.g. a non-positive-definite covariance) as ValueError.
SOLVER_EXCEPTIONS: tuple[type[BaseException], ...] = (RuntimeError, ValueError)

log = logging.getLogger("vprfuse.fusion")


def solver_message(exc: BaseException) -> str:
    """GTSAM's exception text on one line: ``indeterminate linear system near x671``, or its first sentence."""
    text = " ".join(str(exc).split())
    if "Indeterminate linear system" in text or "Indeterminant linear system" in text:
        sym = re.search(r"\(Symbol: ([^)]+)\)", text)
        return "indeterminate linear system" + (f" near {sym.group(1)}" if sym else "")
    first = text.split(". ")[0]
    return (first[:160] + "...") if len(first) > 160 else first or type(exc).__name__


def record_solver_event(events: list[dict[str, Any]], stage: str, action: str, exc: BaseException, **extra: Any):
    """Record a recovered solver failure in ``events`` (it goes to ``Estimate.info["solver_events"]``) and log one
    warning line."""
    msg = solver_message(exc)
    events.append({"stage": stage, "error": msg, "action": action, **extra})
    log.warning("vprfuse: %s failed (%s); %s", stage, msg, action)


def regularising_prior(values: gtsam.Values, sigmas: tuple[float, float, float]) -> gtsam.NonlinearFactorGraph:
    """A weak ``PriorFactorPose2`` on every pose of ``values`` at its current value: it makes any linear system
    strictly positive definite while moving a well-posed solution by a negligible amount (sigmas m, m, rad)."""
    g = gtsam.NonlinearFactorGraph()
    model = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=np.float64))
    for k in values.keys():
        g.add(gtsam.PriorFactorPose2(k, values.atPose2(k), model))
    return g


# the classes' stubs do not declare their static Create
_ESTIMATORS: dict[str, Any] = {
    "huber": gtsam.noiseModel.mEstimator.Huber,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    "dcs": gtsam.noiseModel.mEstimator.DCS,
    "gm": gtsam.noiseModel.mEstimator.GemanMcClure,
    "tukey": gtsam.noiseModel.mEstimator.Tukey,
}


def kernel_model(base: gtsam.noiseModel.Base, kernel: str | None, config: GraphConfig) -> gtsam.noiseModel.Base:
    """``base`` under the M-estimator ``kernel`` (width from ``config.kernel_params``); ``None`` keeps it Gaussian."""
    if kernel is None:
        return base
    k = float(config.kernel_params.get(kernel, DEFAULT_KERNEL_PARAMS[kernel]))
    return gtsam.noiseModel.Robust.Create(_ESTIMATORS[kernel].Create(k), base)


def fix_factor(i: int, pose: np.ndarray, sigma_m: float, kernel: str | None, config: GraphConfig) -> Any:
    """The VPR fix of frame ``i`` at the matched reference pose (x m, y m, yaw rad), sigma metres."""
    if config.fix_factor == "pose":
        base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_m, sigma_m, config.fix_yaw_sigma_rad]))
        return gtsam.PriorFactorPose2(X(i), gtsam.Pose2(*pose), kernel_model(base, kernel, config))
    base = gtsam.noiseModel.Isotropic.Sigma(2, sigma_m)
    return gtsam.PoseTranslationPrior2D(X(i), np.array(pose[:2]), kernel_model(base, kernel, config))


def anchor_factor(i: int, pose: np.ndarray, config: GraphConfig) -> Any:
    """The weak prior that fixes the heading gauge at the anchor frame ``i``."""
    s = config.anchor_position_sigma_m
    model = gtsam.noiseModel.Diagonal.Sigmas(np.array([s, s, config.heading_prior_sigma_rad]))
    return gtsam.PriorFactorPose2(X(i), gtsam.Pose2(*pose), model)


def covariance_model(cov: np.ndarray) -> gtsam.noiseModel.Base:
    """A diagonal model where ``cov`` (3, 3) is diagonal, else a full Gaussian one."""
    if cov[0, 1] == 0 and cov[0, 2] == 0 and cov[1, 2] == 0:
        return gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(cov)))
    return gtsam.noiseModel.Gaussian.Covariance(cov)


def odometry_graph(
    odom: np.ndarray, q: np.ndarray, f0: int, anchor_pose: np.ndarray, config: GraphConfig
) -> gtsam.NonlinearFactorGraph:
    """Anchor prior (factor 0) and the odometry chain from frame f0 (factors 1..N-1-f0); ``q`` (N, 3, 3) per step."""
    g = gtsam.NonlinearFactorGraph()
    g.add(anchor_factor(f0, anchor_pose, config))
    rel = se2.between(odom[f0:-1], odom[f0 + 1 :])
    diag = np.all(q[:, [0, 0, 1], [1, 2, 2]] == 0, axis=1)
    sig = np.sqrt(np.maximum(np.diagonal(q, axis1=1, axis2=2), 0.0))
    for k, i in enumerate(range(f0 + 1, len(odom))):
        model = gtsam.noiseModel.Diagonal.Sigmas(sig[i]) if diag[i] else gtsam.noiseModel.Gaussian.Covariance(q[i])
        g.add(gtsam.BetweenFactorPose2(X(i - 1), X(i), gtsam.Pose2(*rel[k]), model))
    return g


def values_from(poses: np.ndarray, first: int) -> gtsam.Values:
    """``X(first + k) = poses[k]`` for poses of shape (M, 3)."""
    v = gtsam.Values()
    for k, p in enumerate(poses):
        v.insert(X(first + k), gtsam.Pose2(p[0], p[1], p[2]))
    return v


def extract_poses(values: gtsam.Values, n: int) -> np.ndarray:
    """The ``n`` Pose2 values in key order, shape (n, 3)."""
    out = np.asarray(gtsam.utilities.extractPose2(values), dtype=np.float64).reshape(-1, 3)
    if len(out) != n:
        raise RuntimeError(f"expected {n} poses, optimiser returned {len(out)}")
    return out


def position_sigma(cov: np.ndarray) -> np.ndarray:
    """sqrt of the mean of the x and y variances of covariances (..., 3, 3), metres."""
    return np.sqrt(np.maximum(0.5 * (cov[..., 0, 0] + cov[..., 1, 1]), 0.0))


def run_with_stack(fn: Callable[[], T], big: bool, stack_bytes: int) -> T:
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


def lm_params(config: GraphConfig) -> gtsam.LevenbergMarquardtParams:
    """Levenberg-Marquardt parameters from ``config``."""
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(config.max_iterations)
    p.setRelativeErrorTol(config.relative_error_tol)
    p.setOrderingType(config.ordering)
    p.setDiagonalDamping(config.diagonal_damping)
    p.setVerbosityLM("SILENT")
    return p
