"""Monitor features of a matched log: what a front end that ran elsewhere gives (scores, ranks) and odometry.

A matched log (:mod:`vprfuse.datasets.matched_log`) has no descriptors, so the 192/48 statistics of a distance
vector cannot be computed. What it has per query frame is a short list of scored candidates, the reference pose of
each, and the query's odometry. The monitor judges the frame's best candidate (highest goodness, the front end's
choice) from:

``"scores"`` (5 columns)
    the best goodness; its margin over the second candidate (0 with one candidate); ``log(1 + K)`` for ``K``
    candidates; the mean goodness of the others (the best's where there are none); the share of the other candidates
    whose reference position lies within two tolerances of the best's (candidates that agree among themselves).
``"scores+odo"`` (17 columns)
    those, then the odometry consistency of the best candidate with the earlier frames' best candidates at the six
    look-backs of :data:`~vprfuse.integrity.consistency.CONSISTENCY_LAGS`
    (:func:`~vprfuse.integrity.consistency.odometry_consistency`), then its *support* at the look-backs of
    :data:`SUPPORT_LAGS`: the smallest residual over *every* candidate of the earlier frame, not only its best. On a
    log where most best matches are wrong the earlier best is rarely right, but one of the earlier frame's candidates
    often is; a correct fix is then confirmed by it and odometry, a wrong one is not. Last, the support of the
    frame's rival places (:func:`rival_support`): in an aliased corridor the best-scoring place may be consistent
    with earlier wrong candidates, but the true place is then often a candidate too, and better supported.

Every feature uses the current and earlier frames only (causal), in tolerances where it is a length, and no ground
truth. The goodness is the score as given, oriented so that larger is better (``MatchedLog.goodness``); its scale is
the front end's, so a monitor is trained on logs of the front end it verifies.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vprfuse.datasets.matched_log import MatchedLog
from vprfuse.errors import ConfigError
from vprfuse.integrity.consistency import _CAP, _rotate, odometry_consistency
from vprfuse.integrity.matching import ground_truth

__all__ = [
    "LOG_LAYOUTS",
    "SUPPORT_LAGS",
    "candidate_support",
    "log_features",
    "log_labels",
    "rival_support",
    "score_features",
]

#: Look-backs of the support features, in tolerances of odometry path length.
SUPPORT_LAGS: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0)
#: Other candidates within this many tolerances of the best one agree with it.
_AGREE_TOLERANCES = 2.0
#: The layouts a matched log provides, with their widths (also in :data:`vprfuse.integrity.features.LAYOUTS`).
LOG_LAYOUTS: dict[str, int] = {"scores": 5, "scores+odo": 5 + 6 + len(SUPPORT_LAGS) + 2}


def score_features(log: MatchedLog) -> np.ndarray:
    """The ``"scores"`` layout, shape (N, 5) (see the module docstring)."""
    n = len(log)
    start = log.frame_start
    count = np.diff(start)
    good = log.goodness
    best = log.best
    g_best = good[best]
    total = np.add.reduceat(good, start[:-1])
    # second best: the best of the frame with its best removed
    masked = good.copy()
    masked[best] = -np.inf
    second = np.maximum.reduceat(masked, start[:-1])
    margin = np.where(count > 1, g_best - np.where(np.isfinite(second), second, g_best), 0.0)
    others = np.where(count > 1, (total - g_best) / np.maximum(count - 1, 1), g_best)
    ref_xy = log.ref_xyyaw[:, :2]
    d = np.hypot(*(ref_xy[log.match_ref] - ref_xy[log.match_ref[best]][log.match_frame]).T)
    near = (d <= _AGREE_TOLERANCES * log.tolerance_m).astype(np.float64)
    agree = (np.add.reduceat(near, start[:-1]) - 1.0) / np.maximum(count - 1, 1)
    out = np.column_stack([g_best, margin, np.log1p(count), others, np.where(count > 1, agree, 0.0)])
    return out.reshape(n, 5)


def _support(log: MatchedLog, ref_rows: np.ndarray, frames: np.ndarray, lag: float) -> np.ndarray:
    """Smallest residual (tolerances) of the fixes at reference rows ``ref_rows`` of frames ``frames`` (both (R,))
    to any candidate of the earlier frame ``lag`` tolerances of odometry behind, moved on by odometry; inf where
    no frame lies that far back."""
    tol = float(log.tolerance_m)
    ref, odom, start = log.ref_xyyaw, log.odom_xyyaw, log.frame_start
    path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(odom[:, :2], axis=0).T))])
    j_of_frame = np.searchsorted(path, path - lag * tol, side="right") - 1
    out = np.full(len(ref_rows), np.inf)
    rows = np.flatnonzero(j_of_frame[frames] >= 0)
    if rows.size == 0:
        return out
    i, j = frames[rows], j_of_frame[frames[rows]]
    counts = start[j + 1] - start[j]
    # the candidates of each row's earlier frame, laid out flat (one run per row)
    owner = np.repeat(np.arange(rows.size), counts)
    offset = np.arange(owner.size) - np.repeat(np.cumsum(counts) - counts, counts)
    cand = log.match_ref[start[j][owner] + offset]
    i_of, j_of = i[owner], j[owner]
    body = _rotate(odom[i_of, :2] - odom[j_of, :2], -odom[j_of, 2])
    pred = ref[cand, :2] + _rotate(body, ref[cand, 2])
    res = np.hypot(*(ref[ref_rows[rows[owner]], :2] - pred).T) / tol
    out[rows] = np.minimum.reduceat(res, np.cumsum(counts) - counts)
    return out


def _feature(residual: np.ndarray) -> np.ndarray:
    return np.log1p(np.minimum(residual, _CAP))


def candidate_support(
    log: MatchedLog, lags: Sequence[float] = SUPPORT_LAGS, match_index: np.ndarray | None = None
) -> np.ndarray:
    """Support of each frame's best candidate by any candidate of an earlier frame, shape (N, len(lags)).

    For look-back ``L`` the earlier frame ``j`` is the last one at least ``L * tolerance`` of odometry path behind
    frame ``i``. Each candidate ``c`` of ``j`` predicts where ``i``'s fix should be, ``ref_xy[c] +
    R(ref_yaw[c]) R(-odom_yaw_j) (odom_xy_i - odom_xy_j)``; the feature is ``log(1 + min(r / tolerance, 50))`` of
    the smallest residual ``r`` to ``i``'s best candidate, and the cap ``log(51)`` where no frame lies that far back.

    Parameters
    ----------
    log : MatchedLog
    lags : sequence of float
        Look-backs, tolerances.
    match_index : ndarray of int, shape (N,), optional
        The reference row judged per frame (default: each frame's best candidate).
    """
    judged = log.match_ref[log.best] if match_index is None else np.asarray(match_index, dtype=np.int64)
    frames = np.arange(len(log))
    return np.column_stack([_feature(_support(log, judged, frames, lag)) for lag in lags]).reshape(len(log), -1)


def rival_support(log: MatchedLog, lags: Sequence[float] = SUPPORT_LAGS) -> np.ndarray:
    """How well the frame's *other* places are supported, shape (N, 2).

    Every candidate farther than two tolerances from the frame's best is a rival place; its support is the smallest
    residual over the look-backs (as :func:`candidate_support`). Columns: ``log(1 + min(r, 50))`` of the best
    supported rival (the cap where there is none), and ``log(1 + n)`` of the rivals supported within one tolerance.
    A best candidate that scores highest while another place is the one odometry and earlier candidates confirm
    (an aliased corridor) is then told apart from one that has no such rival.
    """
    n = len(log)
    frames = log.match_frame
    res = np.min([_support(log, log.match_ref, frames, lag) for lag in lags], axis=0)
    ref_xy = log.ref_xyyaw[:, :2]
    d = np.hypot(*(ref_xy[log.match_ref] - ref_xy[log.match_ref[log.best]][frames]).T)
    rival = d > _AGREE_TOLERANCES * log.tolerance_m
    best_rival = np.full(n, np.inf)
    np.minimum.at(best_rival, frames[rival], res[rival])
    supported = np.bincount(frames[rival & (res <= 1.0)], minlength=n)
    return np.column_stack([_feature(best_rival), np.log1p(supported)])


def log_features(log: MatchedLog, layouts: Sequence[str]) -> dict[str, np.ndarray]:
    """The requested layouts of :data:`LOG_LAYOUTS` for every frame of ``log``, each shape (N, width)."""
    unknown = [name for name in layouts if name not in LOG_LAYOUTS]
    if unknown:
        raise ConfigError(
            f"matched log: layout {unknown[0]!r} needs descriptors, which a matched log does not have; "
            f"expected some of {', '.join(LOG_LAYOUTS)}"
        )
    out: dict[str, np.ndarray] = {}
    scores = score_features(log)
    if "scores" in layouts:
        out["scores"] = scores
    if "scores+odo" in layouts:
        best = log.match_ref[log.best]
        odo = odometry_consistency(best, log.ref_xyyaw, log.odom_xyyaw, log.tolerance_m)
        out["scores+odo"] = np.hstack([scores, odo, candidate_support(log), rival_support(log)])
    return out


def log_labels(log: MatchedLog) -> np.ndarray:
    """1 where a frame's best candidate is within tolerance of its ground truth (docs/paper.md §2), shape (N,).

    Raises
    ------
    ConfigError
        The log has no ground truth.
    """
    if log.gt_xyyaw is None:
        raise ConfigError(f"matched log {log.source}: no ground truth (ground_truth.tum), needed for labels")
    gt = ground_truth(log.gt_xyyaw[:, :2], log.ref_xyyaw[:, :2], log.match_ref[log.best], log.tolerance_m)
    return gt.labels.astype(np.int64)
