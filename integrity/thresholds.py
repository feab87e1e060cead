"""Naive distance-threshold monitors: accept a match whose best-match distance is small enough (docs/paper.md §5).

:class:`ThresholdMonitor` reads layout ``"distance"`` (``X[:, 0]`` = best-match distance) and accepts ``d <= tau``
(``d < tau`` with ``strict=True``). The paper's two diagnostic thresholds come from
:func:`calibrate_naive_thresholds`: ``N_P`` matches the MLP's training precision, ``N_R`` its training query recall.
Which comparison to use follows the authors: Experiment 1 accepts ``d < N`` (strict), Experiment 2 ``d <= N``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, Self

import numpy as np
from scipy.special import expit

from vprfuse.errors import ConfigError, DataError
from vprfuse.integrity.monitor import Monitor, check_labels
from vprfuse.integrity.precision_recall import precision_recall_curve

#: Logistic width of :meth:`ThresholdMonitor.predict_proba` as a share of the training distances' P95 - P5 spread.
WIDTH_SHARE = 0.05


class ThresholdMonitor(Monitor):
    """Accept a VPR match when its best-match distance is at most ``threshold_distance``.

    Parameters
    ----------
    threshold_distance : float, optional
        ``tau``, in the units of the match distances. None = not fitted yet (call :meth:`fit`). NaN accepts
        nothing (what :func:`calibrate_naive_thresholds` returns when no target exists).
    strict : bool
        Accept ``d < tau`` instead of ``d <= tau`` (the authors' Experiment 1 comparison, docs/paper.md §11.7).
    width : float, optional
        Width ``w`` of the logistic in :meth:`predict_proba`, distance units. Default: ``WIDTH_SHARE`` (5 %) of the
        P95 - P5 spread of the distances seen by :meth:`fit` or the calibration; for a hand-built monitor
        ``WIDTH_SHARE * |tau|`` (or 0.05 where ``tau = 0``).

    Notes
    -----
    ``predict_proba(d) = 1 / (1 + exp(-(tau - d) / w))``: a smooth, monotone stand-in for the hard decision, 0.5 at
    ``d = tau``, 0.88 one width below it and 0.12 one width above; ``threshold`` is 0.5, so ``predict_proba >=
    threshold`` accepts exactly ``d <= tau`` up to rounding within ~1e-16·w of tau. :meth:`predict` without a
    threshold compares the distance itself, exactly (``<=``, or ``<`` when strict).
    """

    kind = "threshold"

    def __init__(self, threshold_distance: float | None = None, strict: bool = False, width: float | None = None):
        self.layout = "distance"
        self.threshold = 0.5
        tau = None if threshold_distance is None else _as_float(threshold_distance, "threshold_distance")
        self.threshold_distance = tau
        if self.threshold_distance is not None and self.threshold_distance == -np.inf:
            raise ConfigError("threshold_distance: expected a finite distance, +inf (accept all) or NaN, got -inf")
        self.strict = bool(strict)
        if width is not None:
            width = _as_float(width, "width")
            if not (np.isfinite(width) and width > 0):
                raise ConfigError(f"width: expected a positive distance, got {width!r}")
        self.width = width
        self.width_: float | None = None

    @classmethod
    def from_calibration(
        cls, calibration: NaiveThresholds, which: Literal["n_p", "n_r"], strict: bool = False
    ) -> ThresholdMonitor:
        """The ``N_P`` (``which="n_p"``) or ``N_R`` (``"n_r"``) monitor of a :func:`calibrate_naive_thresholds` run."""
        if which not in ("n_p", "n_r"):
            raise ConfigError(f"which: expected 'n_p' or 'n_r', got {which!r}")
        mon = cls(getattr(calibration, which), strict=strict)
        mon.width_ = _width_from_spread(calibration.distance_spread)
        return mon

    def get_params(self) -> dict[str, Any]:
        """Constructor parameters (scikit-learn style)."""
        return {"threshold_distance": self.threshold_distance, "strict": self.strict, "width": self.width}

    @property
    def effective_width(self) -> float:
        """The logistic width used by :meth:`predict_proba` (see ``width``), distance units."""
        if self.width is not None:
            return self.width
        if self.width_ is not None:
            return self.width_
        tau = self.threshold_distance
        return WIDTH_SHARE * abs(tau) if tau is not None and np.isfinite(tau) and tau != 0 else WIDTH_SHARE

    def fit(self, X: np.ndarray, y: np.ndarray) -> Self:
        """Choose ``tau`` maximising training accuracy (ties: the largest, i.e. most accepting, threshold).

        The candidate cuts lie between consecutive distinct distances; ``tau`` is placed midway between the last
        accepted and the first rejected distance (at the largest distance when all are accepted), so the strict
        and non-strict comparisons give the same training verdicts.

        Parameters
        ----------
        X : ndarray, shape (N, 1)
            Best-match distances.
        y : ndarray, shape (N,)
            1 where the best match is in tolerance.
        """
        X, y = self._check_Xy(X, y)
        d = X[:, 0]
        values, inverse = np.unique(d, return_inverse=True)
        pos = np.bincount(inverse, weights=y, minlength=values.size)
        neg = np.bincount(inverse, weights=1 - y, minlength=values.size)
        # k = number of distinct values accepted, 0..U
        correct = np.concatenate([[0.0], np.cumsum(pos)]) + (neg.sum() - np.concatenate([[0.0], np.cumsum(neg)]))
        k = int(np.flatnonzero(correct == correct.max())[-1])
        if k == 0:
            tau = np.nextafter(values[0], -np.inf)
        elif k == values.size:
            tau = np.nextafter(values[-1], np.inf) if self.strict else values[-1]
        else:
            tau = 0.5 * (values[k - 1] + values[k])
        self.threshold_distance = float(tau)
        self.width_ = _width_from_spread(_spread(d))
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Logistic of ``(tau - d) / width`` per row, shape (N,); all 0 when ``tau`` is NaN."""
        self._require_fitted()
        d = self._check_X(X)[:, 0]
        tau = self.threshold_distance
        assert tau is not None  # fitted
        if np.isnan(tau):
            return np.zeros_like(d)
        with np.errstate(invalid="ignore"):
            return expit((tau - d) / self.effective_width)

    def predict(self, X: np.ndarray, threshold: float | None = None) -> np.ndarray:
        """Accept where ``d <= tau`` (``d < tau`` if strict), shape (N,) bool.

        With ``threshold`` given, accept where ``predict_proba(X) >= threshold`` instead.
        """
        if threshold is not None:
            return super().predict(X, threshold)
        self._require_fitted()
        d = self._check_X(X)[:, 0]
        return d < self.threshold_distance if self.strict else d <= self.threshold_distance

    # --- persistence ---------------------------------------------------------------------------------------------
    def accept(
        self,
        features: Mapping[str, np.ndarray],
        match_distance: np.ndarray,
        comparison: str = "monitor",
        causal: bool = False,
    ) -> np.ndarray:
        """Verdict per query, shape (N,) bool, on the best-match distances ``d``: ``d < tau`` for ``comparison =
        "strict"`` (the authors' Experiment 1), ``d <= tau`` for ``"inclusive"`` (their Experiment 2), else
        :meth:`predict` on ``features["distance"]`` (which honours :attr:`strict`)."""
        if comparison == "monitor":
            return super().accept(features, match_distance, comparison, causal)
        self._require_fitted()
        tau = float(self.threshold_distance)  # type: ignore[arg-type]  # fitted: not None
        return match_distance < tau if comparison == "strict" else match_distance <= tau

    def _is_fitted(self) -> bool:
        return self.threshold_distance is not None

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"params": self.get_params(), "fitted_width": self.width_}, {}

    @classmethod
    def _from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        mon = cls(**meta["params"])
        if mon.threshold_distance is None:
            raise ValueError("field 'threshold_distance' is missing")
        mon.threshold = float(meta["threshold"])
        mon.width_ = None if meta.get("fitted_width") is None else float(meta["fitted_width"])
        return mon


@dataclass(frozen=True)
class NaiveThresholds:
    """The N_P / N_R calibration of docs/paper.md §5, with the curves it was read from.

    Attributes
    ----------
    n_p, n_r : float
        Distance thresholds whose distance-only precision (N_P) / query recall (N_R) is closest to the target; NaN
        when the target is undefined (the reference accepts nothing). Recall here is the authors' query recall
        (:mod:`vprfuse.integrity.precision_recall`: every rejection is a miss).
    target_precision, target_query_recall : float
        The reference's (MLP's) in-sample precision and query recall: the closed-loop curve at the last threshold.
    precision_at_n_p, query_recall_at_n_r : float
        What the distance-only rule reaches at N_P / N_R.
    n_p_index, n_r_index : int
        Their indices into ``thresholds`` (-1 when undefined).
    thresholds : ndarray, shape (n_points,)
        ``linspace(min d, max d, n_points)``.
    precision, query_recall : ndarray, shape (n_points,)
        Distance-only curve: accept ``d <= tau``.
    closed_precision, closed_query_recall : ndarray, shape (n_points,)
        Closed-loop curve: accept ``d <= tau`` and the reference's verdict.
    distance_spread : float
        P95 - P5 of the calibration distances (sets the width of the monitors' probabilities).
    """

    n_p: float
    n_r: float
    target_precision: float
    target_query_recall: float
    precision_at_n_p: float
    query_recall_at_n_r: float
    n_p_index: int
    n_r_index: int
    thresholds: np.ndarray
    precision: np.ndarray
    query_recall: np.ndarray
    closed_precision: np.ndarray
    closed_query_recall: np.ndarray
    distance_spread: float

    def monitors(self, strict: bool = False) -> dict[str, ThresholdMonitor]:
        """``{"n_p": ThresholdMonitor(N_P), "n_r": ThresholdMonitor(N_R)}`` with the given comparison."""
        return {w: ThresholdMonitor.from_calibration(self, w, strict=strict) for w in ("n_p", "n_r")}


def calibrate_naive_thresholds(
    best_distance: np.ndarray, labels: np.ndarray, reference_accept: np.ndarray, n_points: int = 2000
) -> NaiveThresholds:
    """N_P and N_R exactly as the authors' ``make_naive_thresholds`` (docs/paper.md §5).

    1. Sweep ``n_points`` thresholds ``linspace(min d, max d)``.
    2. Distance-only curve: accept ``d <= tau``; closed-loop curve: accept ``d <= tau`` and ``reference_accept``.
       Precision and the authors' query recall (every rejection is a miss) of
       :func:`~vprfuse.integrity.precision_recall.precision_recall_curve`.
    3. Targets = the closed-loop precision and query recall at the last threshold (every distance passes, so: the
       reference monitor alone).
    4. N_P = the threshold whose distance-only precision is closest to the target precision (NaN precisions
       ignored), N_R likewise for query recall; ties go to the largest index.

    Parameters
    ----------
    best_distance : ndarray, shape (N,)
        Best-match distance per query of the calibration (training) set.
    labels : ndarray, shape (N,)
        1 where that match is in tolerance.
    reference_accept : ndarray of bool, shape (N,)
        The reference monitor's verdicts on the same queries (the MLP's in-sample predictions).
    n_points : int
        Number of thresholds swept (authors 2000).

    Returns
    -------
    NaiveThresholds
    """
    try:
        d = np.asarray(best_distance, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError("best_distance: expected a 1-D array of distances") from None
    if d.ndim != 1 or d.size == 0:
        raise DataError(f"best_distance: expected a non-empty 1-D array of distances, got shape {d.shape}")
    bad = np.flatnonzero(~np.isfinite(d))
    if bad.size:
        raise DataError(f"best_distance: row {bad[0]} is not finite; distances must be finite")
    y = check_labels(labels, d.size, "labels")
    ref = check_labels(reference_accept, d.size, "reference_accept").astype(bool)
    if int(n_points) != n_points or n_points < 2:
        raise ConfigError(f"n_points: expected an integer >= 2, got {n_points!r}")
    thresholds = np.linspace(d.min(), d.max(), int(n_points))
    # accept d <= tau  <=>  -d >= -tau (negation is exact)
    open_curve = precision_recall_curve(-d, y, -thresholds)
    closed_curve = precision_recall_curve(-d, y, -thresholds, accept=ref)
    precision, recall = open_curve.precision, open_curve.query_recall
    closed_p, closed_r = closed_curve.precision, closed_curve.query_recall
    target_p, target_r = float(closed_p[-1]), float(closed_r[-1])
    i_p, i_r = _closest_last(precision, target_p), _closest_last(recall, target_r)
    return NaiveThresholds(
        n_p=float(thresholds[i_p]) if i_p >= 0 else float("nan"),
        n_r=float(thresholds[i_r]) if i_r >= 0 else float("nan"),
        target_precision=target_p,
        target_query_recall=target_r,
        precision_at_n_p=float(precision[i_p]) if i_p >= 0 else float("nan"),
        query_recall_at_n_r=float(recall[i_r]) if i_r >= 0 else float("nan"),
        n_p_index=i_p,
        n_r_index=i_r,
        thresholds=thresholds,
        precision=precision,
        query_recall=recall,
        closed_precision=closed_p,
        closed_query_recall=closed_r,
        distance_spread=_spread(d),
    )


def _closest_last(curve: np.ndarray, target: float) -> int:
    """Index of the value closest to ``target`` (NaN ignored; ties -> largest index); -1 if none or target NaN."""
    if np.isnan(target):
        return -1
    diff = np.abs(curve - target)
    valid = ~np.isnan(diff)
    if not valid.any():
        return -1
    best = np.min(diff[valid])
    return int(np.flatnonzero(valid & (diff == best))[-1])


def _spread(d: np.ndarray) -> float:
    p5, p95 = np.percentile(d, [5, 95])
    spread = float(p95 - p5)
    return spread if spread > 0 else float(np.max(d) - np.min(d))


def _width_from_spread(spread: float) -> float | None:
    return WIDTH_SHARE * spread if np.isfinite(spread) and spread > 0 else None


def _as_float(value: Any, name: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
