"""Monitor features of a matched log: what a front end that ran elsewhere gives (scores, ranks) and odometry.

A matched log (:mod:`vprfuse.datasets.matched_log`) has no descriptors, so the 192/48 statistics of a distance
vector cannot be computed. What it has per query frame is a short list of scored candidates, the reference pose of
each, and the query's odometry. The monitor judges the frame's best candidate (highest goodness, the front end's
choice) from:

``"scores"`` (5 columns)
    the best goodness; its margin over the second candidate (0 with one candidate); ``log(1 + K)`` for ``K``
    candidates; the mean goodness of the others (the best's where there are none); the share of the other candidates
    whose reference position lies within two tolerances of the best's (candidates that agree among themselves).
``"scores+odo"`` (15 columns)
    those, then the odometry consistency of the best candidate with the earlier frames' best candidates at the six
    look-backs of :data:`~vprfuse.integrity.consistency.CONSISTENCY_LAGS`
    (:func:`~vprfuse.integrity.consistency.odometry_consistency`), then its *support* at the look-backs of
    :data:`SUPPORT_LAGS`: the smallest residual over *every* candidate of the earlier frame, not only its best. On a
    log where most best matches are wrong the earlier best is rarely right, but one of the earlier frame's candidates
    often is; a correct fix is then confirmed by it and odometry, a wrong one is not.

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

__all__ = ["LOG_LAYOUTS", "SUPPORT_LAGS", "candidate_support", "log_features", "log_labels", "score_features"]

#: Look-backs of the support features, in tolerances of odometry path length.
SUPPORT_LAGS: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0)
#: Other candidates within this many tolerances of the best one agree with it.
_AGREE_TOLERANCES = 2.0
#: The layouts a matched log provides, with their widths (also in :data:`vprfuse.integrity.features.LAYOUTS`).
LOG_LAYOUTS: dict[str, int] = {"scores": 5, "scores+odo": 5 + 6 + len(SUPPORT_LAGS)}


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
    n = len(log)
    tol = float(log.tolerance_m)
    ref = log.ref_xyyaw
    odom = log.odom_xyyaw
    judged = ref[log.match_ref[log.best] if match_index is None else np.asarray(match_index, dtype=np.int64)]
    start = log.frame_start
    path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(odom[:, :2], axis=0).T))])
    out = np.full((n, len(lags)), np.log1p(_CAP))
    for c, lag in enumerate(lags):
        j = np.searchsorted(path, path - lag * tol, side="right") - 1
        frames = np.flatnonzero(j >= 0)
        if frames.size == 0:
            continue
        jj = j[frames]
        counts = start[jj + 1] - start[jj]
        # the candidates of each frame's earlier frame, laid out flat (one run per frame)
        owner = np.repeat(np.arange(frames.size), counts)
        offset = np.arange(owner.size) - np.repeat(np.cumsum(counts) - counts, counts)
        cand = log.match_ref[start[jj][owner] + offset]
        i_of, j_of = frames[owner], jj[owner]
        body = _rotate(odom[i_of, :2] - odom[j_of, :2], -odom[j_of, 2])
        pred = ref[cand, :2] + _rotate(body, ref[cand, 2])
        res = np.hypot(*(judged[i_of, :2] - pred).T) / tol
        runs = np.cumsum(counts) - counts
        out[frames, c] = np.log1p(np.minimum(np.minimum.reduceat(res, runs), _CAP))
    return out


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
        out["scores+odo"] = np.hstack([scores, odo, candidate_support(log)])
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
