"""Precision and recall of accepted VPR matches: the one definition used by training, evaluation, metrics and plots.

A monitor *accepts* or *rejects* each query's best match; a label says whether that match is in tolerance.

* **precision** = TP / accepted: the in-tolerance share of the accepted matches.
* **recall** = TP / in tolerance: the accepted share of the in-tolerance matches (the usual definition; accepting
  everything gives recall 1).
* **query recall** = TP / (TP + every rejected query): the authors' definition (docs/paper.md §5.2). A correct
  reference exists for every query, so every rejection counts as a missed localization, a correctly rejected bad
  match included; accepting everything also gives 1. The authors' N_P / N_R calibration and the ``fix_query_recall``
  column use it.

Both recalls carry distinct names everywhere (code, CSV, JSON), so that one run's outputs never show two different
numbers called "recall". A ratio whose denominator is 0 is NaN, never 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Confusion", "PRCurve", "acceptance_metrics", "average_precision", "confusion", "precision_recall_curve"]


def _ratio(num: int | float, den: int | float) -> float:
    return float(num) / float(den) if den else math.nan


@dataclass(frozen=True)
class Confusion:
    """Counts of accepted/rejected against in/out of tolerance.

    Attributes
    ----------
    tp, fp : int
        Accepted and in / out of tolerance.
    fn, tn : int
        Rejected and in / out of tolerance.
    """

    tp: int
    fp: int
    fn: int
    tn: int

    @property
    def n(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    @property
    def precision(self) -> float:
        """TP / accepted (NaN when nothing is accepted)."""
        return _ratio(self.tp, self.tp + self.fp)

    @property
    def recall(self) -> float:
        """TP / in tolerance (NaN when nothing is in tolerance)."""
        return _ratio(self.tp, self.tp + self.fn)

    @property
    def query_recall(self) -> float:
        """TP / (TP + every rejected query), the authors' recall (NaN when the denominator is 0)."""
        return _ratio(self.tp, self.tp + self.fn + self.tn)

    @property
    def accuracy(self) -> float:
        """(TP + TN) / N."""
        return _ratio(self.tp + self.tn, self.n)

    @property
    def accepted_fraction(self) -> float:
        """Accepted / N."""
        return _ratio(self.tp + self.fp, self.n)


def confusion(accepted: np.ndarray, labels: np.ndarray) -> Confusion:
    """Count TP, FP, FN, TN of ``accepted`` (bool, shape (N,)) against ``labels`` (1 = in tolerance, shape (N,))."""
    acc = np.asarray(accepted, dtype=bool)
    y = np.asarray(labels).astype(bool)
    if acc.shape != y.shape:
        raise ValueError(f"accepted has shape {acc.shape}, labels {y.shape}; expected the same")
    tp = int(np.sum(acc & y))
    fp = int(np.sum(acc & ~y))
    fn = int(np.sum(~acc & y))
    return Confusion(tp=tp, fp=fp, fn=fn, tn=int(y.size) - tp - fp - fn)


def acceptance_metrics(accepted: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Quality of a set of accepted best matches, as a flat dict (for tables, CSV and JSON).

    Returns
    -------
    dict
        ``precision``, ``recall``, ``query_recall``, ``accuracy``, ``accepted_fraction`` (floats, NaN where
        undefined) and the counts ``n_accepted``, ``tp``, ``fp``, ``fn``, ``tn``.
    """
    c = confusion(accepted, labels)
    return {
        "precision": c.precision,
        "recall": c.recall,
        "query_recall": c.query_recall,
        "accuracy": c.accuracy,
        "accepted_fraction": c.accepted_fraction,
        "n_accepted": c.tp + c.fp,
        "tp": c.tp,
        "fp": c.fp,
        "fn": c.fn,
        "tn": c.tn,
    }


@dataclass(frozen=True)
class PRCurve:
    """Precision and both recalls of "accept ``score >= t``" per threshold ``t`` (all arrays shape (T,)).

    ``thresholds`` are ordered as given (or decreasing, when taken from the scores).
    """

    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    query_recall: np.ndarray
    accepted_fraction: np.ndarray


def precision_recall_curve(
    scores: np.ndarray,
    labels: np.ndarray,
    thresholds: np.ndarray | None = None,
    accept: np.ndarray | None = None,
) -> PRCurve:
    """Sweep "accept where ``score >= t`` (and ``accept``)" over thresholds.

    Parameters
    ----------
    scores : ndarray, shape (N,)
        Higher = more trusted (a probability; pass ``-distance`` for a distance, with ``-tau`` thresholds).
    labels : ndarray, shape (N,)
        1 where the match is in tolerance.
    thresholds : ndarray, shape (T,), optional
        Default: every distinct score, decreasing (each point of the curve once).
    accept : ndarray of bool, shape (N,), optional
        Further verdicts a match must also pass (the closed-loop curve of the N_P / N_R calibration).

    Returns
    -------
    PRCurve
    """
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(labels).astype(bool)
    if s.shape != y.shape or s.ndim != 1:
        raise ValueError(f"scores {s.shape} and labels {y.shape} must be 1-D of the same length")
    ok = np.ones(s.shape, dtype=bool) if accept is None else np.asarray(accept, dtype=bool)
    t = np.unique(s)[::-1] if thresholds is None else np.asarray(thresholds, dtype=np.float64)
    order = np.argsort(-s, kind="stable")
    desc = -s[order]
    # number of rows with score >= t: rows whose -score <= -t
    above = np.searchsorted(desc, -t, side="right")
    accepted = np.concatenate([[0], np.cumsum(ok[order])])[above]
    tp = np.concatenate([[0], np.cumsum((ok & y)[order])])[above]
    n_pos, n = int(y.sum()), s.size
    with np.errstate(divide="ignore", invalid="ignore"):
        precision = np.where(accepted > 0, tp / accepted, np.nan)
        recall = np.where(n_pos > 0, tp / max(n_pos, 1), np.nan)
        rejected = n - accepted
        query_recall = np.where(tp + rejected > 0, tp / (tp + rejected), np.nan)
        frac = accepted / n if n else np.full(t.shape, np.nan)
    return PRCurve(t, precision, recall, query_recall, frac)


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Average precision of ranking by ``scores`` (scikit-learn's step-wise AP); NaN without both classes."""
    from sklearn.metrics import average_precision_score

    y = np.asarray(labels).astype(bool)
    if y.size == 0 or y.all() or not y.any():
        return math.nan
    return float(average_precision_score(y, np.asarray(scores, dtype=np.float64)))
