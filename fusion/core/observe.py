"""From traverses and monitors to :class:`VPRObservations`: match, featurise, verify."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from vprfuse.datasets.gt_frame import share_ground_truth_frame
from vprfuse.datasets.traverse import Traverse, read_caveats
from vprfuse.errors import ConfigError
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.integrity.checks import check_monitor_fits, check_pair, check_tolerance
from vprfuse.integrity.gate_report import gate_summary
from vprfuse.integrity.matching import MatchCandidates, ground_truth
from vprfuse.integrity.monitor import Monitor
from vprfuse.integrity.pair_features import pair_features

#: The verdict key of the primary monitor (the one whose probability drives the soft policies).
PRIMARY = "monitor"

#: Nearest references kept per frame by default (what the topometric policies read): on the Nordland route the true
#: place ranked within the first 256 of 1,788 references for 89 % of the frames and within 64 for 74 %.
DEFAULT_CANDIDATES = 256


def accept(
    monitor: Monitor | None,
    features: Mapping[str, np.ndarray],
    match_distance: np.ndarray,
    comparison: str,
    causal: bool = False,
) -> np.ndarray:
    """Verdicts of one monitor on one query set, shape (N,) bool.

    Parameters
    ----------
    monitor : Monitor or None
        None accepts everything (the ``vpr`` baseline).
    features : dict of str to ndarray
        ``VPRMatches.features``; the monitor reads ``features[monitor.layout]``.
    match_distance : ndarray, shape (N,)
        Best-match distances.
    comparison : {"strict", "inclusive", "monitor"}
        For distance-threshold monitors: accept ``d < tau`` (the authors' Experiment 1), ``d <= tau`` (their
        Experiment 2) or the monitor's own rule. Each monitor applies its rule itself
        (:meth:`~vprfuse.integrity.monitor.Monitor.accept`); learned ones ignore ``comparison``.
    causal : bool
        A self-calibrating monitor's verdicts from its running fit (frames before each one) instead of its fit over
        the whole log.
    """
    n = match_distance.shape[0]
    if monitor is None:
        return np.ones(n, dtype=bool)
    if comparison not in ("strict", "inclusive", "monitor"):
        raise ConfigError(f"argument 'comparison' must be strict, inclusive or monitor, got {comparison!r}")
    return monitor.accept(features, match_distance, comparison, causal=causal)


#: Default lag of the standardised candidates, in tolerances of odometry (``observe(standardise=True)``).
STANDARDISE_LAG_TOLERANCES = 20.0


def judge(
    monitors: Mapping[str, Monitor | None],
    features: Mapping[str, np.ndarray],
    match_distance: np.ndarray,
    comparison: str,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any], dict[str, np.ndarray]]:
    """Every monitor's verdicts on one log (:func:`accept`), the causal verdicts of those that self-calibrate, a
    :func:`~vprfuse.integrity.gate_report.gate_summary` per monitor and its ``predict_proba`` scores (None monitors
    accept all and get neither). Each monitor scores the log once; a self-calibrating one is judged by
    :meth:`~vprfuse.integrity.monitor.Monitor.log_thresholds` of those scores."""
    verdicts = {"vpr": np.ones(len(match_distance), dtype=bool)}
    causal: dict[str, np.ndarray] = {}
    gates: dict[str, Any] = {}
    scores: dict[str, np.ndarray] = {}
    for name, mon in monitors.items():
        if mon is None:
            verdicts[name] = accept(mon, features, match_distance, comparison)
            continue
        s = scores[name] = mon.predict_proba(mon.features_of(features))
        whole = None
        if getattr(mon, "self_calibrate", False):
            whole = mon.log_thresholds(s)
            verdicts[name] = s >= whole
            causal[name] = s >= mon.log_thresholds(s, causal=True)
        else:
            verdicts[name] = accept(mon, features, match_distance, comparison)
        gates[name] = gate_summary(
            s,
            verdicts[name],
            float(mon.threshold),
            log_thresholds=whole,
            accepted_causal=causal.get(name),
            accepted_trained=None if whole is None else s >= mon.threshold,
        )
    return verdicts, causal, gates, scores


def _lag_frames(query: Traverse, tolerance_m: float, lag_m: float | None) -> int:
    """Frames covering ``lag_m`` metres of the query's odometry at its median step."""
    if lag_m is not None and not (isinstance(lag_m, int | float) and math.isfinite(lag_m) and lag_m >= 0):
        raise ConfigError(f"argument 'standardise_lag_m': expected a distance >= 0 in metres, got {lag_m!r}")
    lag_m = STANDARDISE_LAG_TOLERANCES * tolerance_m if lag_m is None else float(lag_m)
    steps = np.diff(query.odometer_m)
    step = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 0.0
    return int(math.ceil(lag_m / step)) if step > 0 else 0


def _check_arguments(
    monitors: Mapping[str, Monitor | None] | None,
    tolerance_m: float,
    primary: str,
    candidates: int,
    workers: int | None,
    metadata: Mapping[str, Any] | None,
) -> tuple[Mapping[str, Monitor | None], float]:
    """:func:`observe`'s arguments, checked before any matching; the monitors (None: none) and the tolerance."""
    monitors = {} if monitors is None else monitors
    if not isinstance(monitors, Mapping):
        raise ConfigError(
            f"observe: argument 'monitors' must map gate names to monitors, got {type(monitors).__name__}"
        )
    tol = check_tolerance(tolerance_m, "observe: argument 'tolerance_m'")
    for name, value, least in (("candidates", candidates, 0), ("workers", workers, 1)):
        if value is None and name == "workers":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ConfigError(f"observe: argument '{name}' must be an int >= {least}, got {value!r}")
    if metadata is not None and not isinstance(metadata, Mapping):
        raise ConfigError(f"observe: argument 'metadata' must be a mapping, got {type(metadata).__name__}")
    if primary != PRIMARY and primary not in monitors:
        raise ConfigError(
            f"observe: argument 'primary' names {primary!r}, which is not among the monitors {list(monitors)}"
        )
    return monitors, tol


def observe(
    reference: Traverse,
    query: Traverse,
    monitors: Mapping[str, Monitor | None] | None,
    tolerance_m: float,
    comparison: str = "monitor",
    primary: str = PRIMARY,
    metadata: Mapping[str, Any] | None = None,
    max_elements: int = 2**24,
    progress: bool = False,
    workers: int | None = None,
    allow_unrecorded: bool = False,
    candidates: int = DEFAULT_CANDIDATES,
    standardise: bool = False,
    standardise_lag_m: float | None = None,
) -> VPRObservations:
    """Match every query frame against the reference and record what each monitor says of the match.

    Parameters
    ----------
    reference, query : Traverse
        Both with descriptors of the same dimension; the reference must have ground-truth poses (the VPR fix of a
        query is the matched reference pose). The query's ground truth, when present, adds the ``"oracle"`` gate
        (labels of docs/paper.md §2, ``<=`` tolerance) and enables metrics.
        The query's ``odom_covariance``, when the bag carried one, becomes the observations' (the localizers
        then derive the odometry noise from it, see :mod:`vprfuse.fusion.core.noise`).
    monitors : mapping of str to Monitor, or None
        Gate name to monitor, e.g. ``{"monitor": mlp, "svm": svm, "np": n_p, "nr": n_r}``; a None monitor accepts
        every match; None: no monitors.
    tolerance_m : float
        Localization tolerance, metres.
    comparison : {"monitor", "strict", "inclusive"}
        How threshold monitors compare distances (see :func:`accept`).
    primary : str
        The monitor whose ``predict_proba`` fills :attr:`VPRObservations.probability`.
    metadata : mapping, optional
        Merged into the observations' metadata.
    max_elements : int
        Bound on distance-matrix elements held at once during matching.
    workers : int, optional
        Matching threads (default: every CPU this process may use); the result does not depend on it.
    allow_unrecorded : bool
        Accept monitors without a record of the descriptor they were trained on (refused by default where the
        query names its descriptor, :func:`~vprfuse.integrity.training.check_monitor_fits`).
    candidates : int
        Nearest references kept per frame, from the matching's own distances
        (:class:`~vprfuse.integrity.matching.MatchCandidates`); 0 keeps none (the topometric policies then cannot
        run).
    standardise : bool
        Rank the candidates by each reference's distance standardised over the queries before (causal; a map
        stretch near every query then stops attracting the topometric filter, ``docs/topometric.md``). The best
        match, the monitors' verdicts and the graph policies are unchanged.
    standardise_lag_m : float, optional
        Odometry just before a frame whose queries stay out of its statistics (they see the same place); default
        :data:`STANDARDISE_LAG_TOLERANCES` tolerances. Turned into frames with the query's median step.
    """
    monitors, tolerance_m = _check_arguments(monitors, tolerance_m, primary, candidates, workers, metadata)
    check_pair(reference, query, need_query_gt=False)
    query = share_ground_truth_frame(reference, query)
    for name, mon in monitors.items():
        if mon is not None:
            check_monitor_fits(mon, query, name=f"{name} monitor", allow_unrecorded=allow_unrecorded)
    layouts = tuple(sorted({m.layout for m in monitors.values() if m is not None} | {"distance"}))
    m = pair_features(
        reference,
        query,
        tolerance_m,
        layouts,
        max_elements=max_elements,
        progress=progress,
        workers=workers,
        candidates=candidates,
        standardise=standardise,
        standardise_lag=_lag_frames(query, tolerance_m, standardise_lag_m) if standardise else 0,
    )
    ref_xyyaw = reference.gt_xyyaw
    assert ref_xyyaw is not None  # check_pair refused a reference without it
    verdicts, causal_verdicts, gates, scores = judge(monitors, m.features, m.match_distance, comparison)
    if query.gt_xyyaw is not None:
        gt = ground_truth(query.gt_xyyaw[:, :2], ref_xyyaw[:, :2], m.match_index, tolerance_m)
        verdicts.setdefault("oracle", gt.labels.astype(bool))
    probability = scores.get(primary)
    return VPRObservations(
        times_s=query.times_s,
        odom_xyyaw=query.odom_xyyaw,
        match_index=m.match_index,
        match_distance=m.match_distance,
        ref_xyyaw=ref_xyyaw,
        tolerance_m=tolerance_m,
        probability=probability,
        verdicts=verdicts,
        gt_xyyaw=query.gt_xyyaw,
        odom_covariance=query.odom_covariance,
        metadata={
            "reference": reference.source,
            "query": query.source,
            "descriptor": query.metadata.get("descriptor"),
            "monitors": {k: (None if v is None else v.kind) for k, v in monitors.items()},
            "candidates": "standardised" if standardise and candidates else "raw",
            # a partial read or a gap of either input stays on record in every output made from these
            "inputs": {"reference": read_caveats(reference), "query": read_caveats(query)},
            "gates": gates,
            **dict(metadata or {}),
        },
        candidates=m.candidates,
        causal_verdicts=causal_verdicts,
    )


#: Candidates per frame a matched log passes to the topometric policies (its best by goodness), besides the one
#: background column every frame gets.
LOG_CANDIDATES = 32


def log_candidates(log: Any, k_max: int = LOG_CANDIDATES) -> MatchCandidates:
    """A matched log's candidates as :class:`~vprfuse.integrity.matching.MatchCandidates`, shape (N, K + 1).

    The distance of a candidate is its goodness negated (``-score`` for similarities, the score for distances).
    Frames with fewer than ``K`` candidates are padded, and every frame ends with one background column standing for
    the references the front end did not return: its distance is the frame's worst one plus the median spread of
    the log's frames (so a frame with one candidate still points at its place), its reference the one farthest
    along the reference's rows from the frame's best (a padded column is then neutral in the topometric
    likelihood). ``row_median`` is that background distance.
    """
    n = len(log)
    start = log.frame_start
    count = np.diff(start)
    k = int(min(k_max, count.max()))
    order = np.lexsort((np.arange(len(log.match_frame)), -log.goodness, log.match_frame))
    rank0 = np.arange(len(order)) - start[log.match_frame[order]]
    keep = rank0 < k
    rows, cols = log.match_frame[order][keep], rank0[keep]
    dist = np.full((n, k + 1), np.nan)
    index = np.zeros((n, k + 1), dtype=np.int64)
    dist[rows, cols] = -log.goodness[order][keep]
    index[rows, cols] = log.match_ref[order][keep]
    d_min = dist[:, 0]
    d_worst = np.nanmax(dist, axis=1)
    spreads = d_worst - d_min
    unit = float(np.median(spreads[spreads > 0])) if np.any(spreads > 0) else 1.0
    background = d_worst + unit
    n_ref = len(log.ref_xyyaw)
    far = np.where(index[:, 0] < n_ref // 2, n_ref - 1, 0)
    empty = np.isnan(dist)
    dist[empty] = np.broadcast_to(background[:, None], dist.shape)[empty]
    index[empty] = np.broadcast_to(far[:, None], index.shape)[empty]
    return MatchCandidates(index, dist, background)


def observe_log(
    log: Any,
    monitors: Mapping[str, Monitor | None] | None,
    comparison: str = "monitor",
    primary: str = PRIMARY,
    metadata: Mapping[str, Any] | None = None,
    candidates: int = LOG_CANDIDATES,
) -> VPRObservations:
    """A matched log (:class:`~vprfuse.datasets.matched_log.MatchedLog`) as observations: :func:`observe` for place
    matches a front end made elsewhere.

    Each frame's VPR fix is its best candidate (highest goodness, the front end's choice); ``match_distance`` is
    its goodness negated; the monitors read the score-only layouts of :mod:`vprfuse.integrity.log_features`; the
    query's ground truth, where the log has one, adds the ``"oracle"`` gate; the odometry's covariance, where the log
    has one, becomes the observations'. ``candidates``: per frame for the topometric policies
    (:func:`log_candidates`; 0 keeps none).
    """
    from vprfuse.datasets.matched_log import MatchedLog
    from vprfuse.integrity.log_features import log_features, log_labels
    from vprfuse.integrity.log_training import check_log_monitor

    if not isinstance(log, MatchedLog):
        raise ConfigError(f"observe_log: argument 'log' must be a MatchedLog, got {type(log).__name__}")
    monitors, tolerance_m = _check_arguments(monitors, log.tolerance_m, primary, candidates, None, metadata)
    for name, mon in monitors.items():
        if mon is not None:
            check_log_monitor(mon, log, name=f"{name} monitor")
    features = log_features(log, sorted({m.layout for m in monitors.values() if m is not None}))
    best = log.best
    match_index = log.match_ref[best]
    match_distance = -log.goodness[best]
    verdicts, causal_verdicts, gates, scores = judge(monitors, features, match_distance, comparison)
    if log.gt_xyyaw is not None:
        verdicts.setdefault("oracle", log_labels(log).astype(bool))
    probability = scores.get(primary)
    return VPRObservations(
        times_s=log.times_s,
        odom_xyyaw=log.odom_xyyaw,
        match_index=match_index,
        match_distance=match_distance,
        ref_xyyaw=log.ref_xyyaw,
        tolerance_m=tolerance_m,
        probability=probability,
        verdicts=verdicts,
        gt_xyyaw=log.gt_xyyaw,
        odom_covariance=log.odom_covariance,
        metadata={
            "reference": log.source,
            "query": log.source,
            "matched_log": log.source,
            "window_s": log.metadata.get("window_s"),
            "descriptor": "matched-log scores",
            "score_direction": log.score_direction,
            "odometry_noise": log.metadata.get("odometry_noise_read"),
            "monitors": {k: (None if v is None else v.kind) for k, v in monitors.items()},
            "candidates": "matched log",
            "gates": gates,
            **dict(metadata or {}),
        },
        candidates=log_candidates(log, candidates) if candidates else None,
        causal_verdicts=causal_verdicts,
    )
