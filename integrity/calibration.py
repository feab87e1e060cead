"""Calibrated probabilities for a monitor: a monotone map fitted on held-out scores, its error, and an operating point.

A monitor's raw score (the MLP's sigmoid output, trained under the weighted loss of Eq. 1) ranks matches but is not
a probability: alpha > 1 pushes it down, and on a world unlike the training data it is over-confident. A
:class:`Calibration` maps raw scores to ``P(in tolerance)`` and is fitted on **held-out** scores (the
cross-validation predictions of :func:`vprfuse.integrity.training.train_monitor`), never on the rows the network
was trained on:

* ``"platt"``: ``P = 1 / (1 + exp(-(a * logit(s) + b)))``, the logistic regression of the labels on the logit of the
  score (scikit-learn ``LogisticRegression(C=1e6)``'s objective); strictly increasing, so the ranking (and the
  average precision) is the raw score's.
* ``"isotonic"``: scikit-learn ``IsotonicRegression`` (non-decreasing, linear between its knots, clipped at the
  ends); more flexible, but flat stretches tie matches the raw score told apart.

Both are stored as plain arrays (no pickle). The same scores give the same map on every machine: the Platt fit is a
Newton solve run to convergence in float64 (an iterative solver stopped at a tolerance, such as scikit-learn's
L-BFGS, ends wherever the BLAS kernels' rounding led it, 1e-8 apart between CPU kinds) and its two parameters are
then rounded to :data:`PARAMETER_GRID`, far coarser than what rounding can still move.
:func:`expected_calibration_error` and :func:`reliability_curve` measure the fit; :func:`threshold_for_precision`
picks the acceptance threshold that reaches a target precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import expit, logit

from vprfuse.errors import ConfigError, DataError

__all__ = [
    "CALIBRATION_METHODS",
    "Calibration",
    "OperatingPoint",
    "expected_calibration_error",
    "fit_calibration",
    "reliability_curve",
    "threshold_for_precision",
]

CALIBRATION_METHODS = ("platt", "isotonic")
# Raw scores are clipped this far from 0 and 1 before the logit (a sigmoid saturates in float32 near 1e-7).
_EPS = 1e-6
#: The Platt parameters are rounded to multiples of this: a converged float64 solve differs between machines by
#: about 1e-15, so rounding lands on the same value unless a parameter falls within that distance of a midpoint.
PARAMETER_GRID = 1e-9
#: scikit-learn's ``C`` for the Platt fit: an L2 penalty ``a**2 / (2 C)`` on the slope only, which keeps the slope
#: finite where the held-out scores separate the classes.
_PLATT_C = 1e6


@dataclass(frozen=True)
class Calibration:
    """A fitted monotone map from raw monitor scores to probabilities.

    Attributes
    ----------
    method : {"platt", "isotonic"}
    knots_x, knots_y : ndarray
        Platt: ``knots_x = [a, b]`` (``knots_y`` empty). Isotonic: the knots (raw score, probability), ``knots_x``
        increasing; scores between knots are interpolated linearly, outside clipped to the end values.
    """

    method: str
    knots_x: np.ndarray
    knots_y: np.ndarray

    def __call__(self, scores: np.ndarray) -> np.ndarray:
        """Calibrated probabilities of raw ``scores`` (shape (N,)), float64 in [0, 1]."""
        s = np.asarray(scores, dtype=np.float64)
        if self.method == "platt":
            a, b = self.knots_x
            return expit(a * logit(np.clip(s, _EPS, 1 - _EPS)) + b)
        return np.interp(s, self.knots_x, self.knots_y)

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(metadata, arrays) for a monitor file."""
        return {"method": self.method}, {"calibration_x": self.knots_x, "calibration_y": self.knots_y}

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Calibration:
        """Rebuild from :meth:`to_state` (raises ValueError on inconsistent arrays)."""
        method = meta["method"]
        x = np.asarray(arrays["calibration_x"], dtype=np.float64)
        y = np.asarray(arrays["calibration_y"], dtype=np.float64)
        if method == "platt" and x.shape != (2,):
            raise ValueError(f"Platt calibration needs 2 parameters, got shape {x.shape}")
        if method == "isotonic" and (x.ndim != 1 or x.shape != y.shape or x.size < 1 or np.any(np.diff(x) < 0)):
            raise ValueError(f"isotonic calibration needs increasing knots of one shape, got {x.shape}, {y.shape}")
        if method not in CALIBRATION_METHODS:
            raise ValueError(f"calibration method {method!r} is not one of {CALIBRATION_METHODS}")
        return cls(method, x, y)


def fit_calibration(scores: np.ndarray, labels: np.ndarray, method: str = "platt") -> Calibration:
    """Fit a :class:`Calibration` of ``method`` on held-out raw ``scores`` (N,) and their ``labels`` (N,), 1 = in tol.

    Raises
    ------
    DataError
        Fewer than two rows of each class (nothing to calibrate against).
    """
    if method not in CALIBRATION_METHODS:
        raise ConfigError(f"calibration: method must be one of {CALIBRATION_METHODS}, got {method!r}")
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(labels).astype(np.int64)
    n_pos = int(y.sum())
    if min(n_pos, y.size - n_pos) < 2:
        raise DataError(
            f"calibration: held-out data hold {n_pos} in-tolerance and {y.size - n_pos} out-of-tolerance matches; "
            "at least 2 of each are needed"
        )
    if method == "platt":
        z = logit(np.clip(s, _EPS, 1 - _EPS))
        a, b = _platt_newton(z, y.astype(np.float64))
        params = np.round(np.array([a, b]) / PARAMETER_GRID) * PARAMETER_GRID
        return Calibration("platt", params, np.zeros(0))
    from sklearn.isotonic import IsotonicRegression

    iso = IsotonicRegression(y_min=0.0, y_max=1.0, out_of_bounds="clip").fit(s, y)
    return Calibration("isotonic", np.asarray(iso.X_thresholds_, float), np.asarray(iso.y_thresholds_, float))


def _platt_newton(z: np.ndarray, y: np.ndarray, max_iter: int = 200) -> tuple[float, float]:
    """Slope and intercept minimising ``sum(logloss(y, expit(a z + b))) + a**2 / (2 C)``: damped Newton to convergence.

    The objective is strictly convex, so Newton with a halving line search converges quadratically; it stops when a
    step no longer changes the parameters in float64, so where it ends does not depend on the rounding of the
    steps before (as a tolerance-stopped solver's does). Sums are taken over sorted rows, so that the order of
    the rows does not matter either.
    """
    order = np.lexsort((y, z))
    z, y = z[order], y[order]
    lam = 1.0 / _PLATT_C

    def loss(a: float, b: float) -> float:
        t = a * z + b
        # log(1 + exp(t)) - y t, stably
        return float(np.sum(np.logaddexp(0.0, t) - y * t) + 0.5 * lam * a * a)

    a, b = 0.0, float(logit(np.clip(y.mean(), _EPS, 1 - _EPS)))
    f = loss(a, b)
    for _ in range(max_iter):
        p = expit(a * z + b)
        r, w = p - y, p * (1.0 - p)
        g = np.array([np.sum(r * z) + lam * a, np.sum(r)])
        h = np.array([[np.sum(w * z * z) + lam, np.sum(w * z)], [np.sum(w * z), np.sum(w)]])
        det = h[0, 0] * h[1, 1] - h[0, 1] * h[1, 0]  # 2 x 2 in closed form: no LAPACK kernel to differ
        if det > 0:
            step = np.array([h[1, 1] * g[0] - h[0, 1] * g[1], h[0, 0] * g[1] - h[1, 0] * g[0]]) / det
        else:
            step = g / max(float(h[0, 0] + h[1, 1]), 1e-12)
        t = 1.0
        while True:
            a_new, b_new = a - t * step[0], b - t * step[1]
            f_new = loss(a_new, b_new)
            if f_new <= f or t < 1e-12:
                break
            t *= 0.5
        if f_new > f:
            break
        small = abs(a_new - a) <= 1e-14 * (1.0 + abs(a)) and abs(b_new - b) <= 1e-14 * (1.0 + abs(b))
        a, b, f = a_new, b_new, f_new
        if small:
            break
    return a, b


def reliability_curve(
    probability: np.ndarray, labels: np.ndarray, n_bins: int = 10
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean predicted probability, observed in-tolerance share and row count per equal-width bin of [0, 1].

    Returns
    -------
    confidence, frequency : ndarray, shape (n_bins,)
        NaN in empty bins.
    count : ndarray of int, shape (n_bins,)
    """
    p = np.clip(np.asarray(probability, dtype=np.float64), 0.0, 1.0)
    y = np.asarray(labels).astype(np.float64)
    b = np.minimum((p * n_bins).astype(np.int64), n_bins - 1)
    count = np.bincount(b, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.bincount(b, weights=p, minlength=n_bins) / count
        freq = np.bincount(b, weights=y, minlength=n_bins) / count
    return conf, freq, count


def expected_calibration_error(probability: np.ndarray, labels: np.ndarray, n_bins: int = 10) -> float:
    """Expected calibration error: ``sum_b (n_b / N) |freq_b - conf_b|`` over 10 equal-width bins; NaN if empty."""
    conf, freq, count = reliability_curve(probability, labels, n_bins)
    n = int(count.sum())
    if n == 0:
        return math.nan
    full = count > 0
    return float(np.sum(count[full] * np.abs(freq[full] - conf[full])) / n)


@dataclass(frozen=True)
class OperatingPoint:
    """An acceptance threshold and what it gives on the data it was chosen on.

    Attributes
    ----------
    threshold : float
        Accept where ``probability >= threshold``.
    precision : float
        On those data, or at the ``inlier_share`` it was chosen for.
    recall, accepted_fraction : float
        On those data (recall = accepted share of the in-tolerance matches).
    reached : bool
        Whether ``precision >= target``; when no threshold reaches it, the most precise one is returned.
    """

    threshold: float
    precision: float
    recall: float
    accepted_fraction: float
    reached: bool


def threshold_for_precision(
    probability: np.ndarray,
    labels: np.ndarray,
    target: float,
    min_accepted: int = 10,
    inlier_share: float | None = None,
) -> OperatingPoint:
    """The lowest threshold whose accepted matches reach ``target`` precision, accepting at least ``min_accepted``.

    The lowest such threshold keeps the most recall. With ``inlier_share`` the precision is the one the same
    threshold would give on a world where that share of the matches is in tolerance (the in- and out-of-tolerance
    rows reweighted: ``pi TPR / (pi TPR + (1 - pi) FPR)``): precision depends on the share of good matches, and a
    world with fewer than the training data would otherwise get less than the target. Where no threshold reaches
    the target, the most precise one (ties to the lower threshold) is returned with ``reached=False``.
    """
    from vprfuse.integrity.precision_recall import precision_recall_curve

    if not 0.0 < target <= 1.0:
        raise ConfigError(f"target precision must lie in (0, 1], got {target!r}")
    p = np.asarray(probability, dtype=np.float64)
    y = np.asarray(labels).astype(bool)
    curve = precision_recall_curve(p, y)
    n_acc = np.rint(curve.accepted_fraction * y.size).astype(np.int64)
    precision = curve.precision
    if inlier_share is not None:
        if not 0.0 < inlier_share <= 1.0:
            raise ConfigError(f"inlier share must lie in (0, 1], got {inlier_share!r}")
        n_pos, n_neg = int(y.sum()), int((~y).sum())
        tpr = curve.recall if n_pos else np.zeros_like(curve.recall)
        fpr = (n_acc - tpr * n_pos) / n_neg if n_neg else np.zeros_like(tpr)
        with np.errstate(invalid="ignore", divide="ignore"):
            den = inlier_share * tpr + (1.0 - inlier_share) * fpr
            precision = np.where(den > 0, inlier_share * tpr / np.where(den > 0, den, 1.0), np.nan)
    enough = n_acc >= min(min_accepted, y.size)
    ok = enough & (precision >= target)
    if ok.any():
        i = int(np.flatnonzero(ok)[-1])  # thresholds decrease: the last one is the lowest
        reached = True
    else:
        prec = np.where(enough & np.isfinite(precision), precision, -np.inf)
        i = int(np.flatnonzero(prec == prec.max())[-1])
        reached = False
    return OperatingPoint(
        threshold=float(curve.thresholds[i]),
        precision=float(precision[i]),
        recall=float(curve.recall[i]),
        accepted_fraction=float(curve.accepted_fraction[i]),
        reached=reached,
    )
