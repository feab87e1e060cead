"""From traverses and monitors to :class:`VPRObservations`: match, featurise, verify."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from vprfuse.datasets.gt_frame import share_ground_truth_frame
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError, DataError
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.integrity.matching import ground_truth
from vprfuse.integrity.monitor import Monitor
from vprfuse.integrity.training import check_monitor_fits, check_pair, check_tolerance, pair_features

#: The verdict key of the primary monitor (the one whose probability drives the soft policies).
PRIMARY = "monitor"

#: Nearest references kept per frame by default (what the topometric policies read): on the Nordland route the true
#: place ranked within the first 256 of 1,788 references for 89 % of the frames and within 64 for 74 %.
DEFAULT_CANDIDATES = 256


def accept(
    monitor: Monitor | None, features: Mapping[str, np.ndarray], match_distance: np.ndarray, comparison: str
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
        For distance-threshold monitors (``kind == "threshold"``): accept ``d < tau`` (the authors' Experiment 1),
        ``d <= tau`` (their Experiment 2) or the monitor's own rule. Other monitors always use their own
        :meth:`~vprfuse.integrity.monitor.Monitor.predict` (an SVM decides by its decision function, not its
        probability).
    """
    n = match_distance.shape[0]
    if monitor is None:
        return np.ones(n, dtype=bool)
    if comparison not in ("strict", "inclusive", "monitor"):
        raise ConfigError(f"argument 'comparison' must be strict, inclusive or monitor, got {comparison!r}")
    if getattr(monitor, "kind", None) == "threshold" and comparison != "monitor":
        tau = float(monitor.threshold_distance)
        return match_distance < tau if comparison == "strict" else match_distance <= tau
    if monitor.layout not in features:
        raise DataError(f"features of layout {monitor.layout!r} were not computed for this set")
    return np.asarray(monitor.predict(features[monitor.layout]), dtype=bool)


#: Default lag of the standardised candidates, in tolerances of odometry (``observe(standardise=True)``).
STANDARDISE_LAG_TOLERANCES = 20.0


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
    verdicts = {"vpr": np.ones(len(query), dtype=bool)}
    for name, mon in monitors.items():
        verdicts[name] = accept(mon, m.features, m.match_distance, comparison)
    if query.gt_xyyaw is not None:
        gt = ground_truth(query.gt_xyyaw[:, :2], reference.gt_xyyaw[:, :2], m.match_index, tolerance_m)
        verdicts.setdefault("oracle", gt.labels.astype(bool))
    prim = monitors.get(primary)
    probability = None if prim is None else prim.predict_proba(m.features[prim.layout])
    return VPRObservations(
        times_s=query.times_s,
        odom_xyyaw=query.odom_xyyaw,
        match_index=m.match_index,
        match_distance=m.match_distance,
        ref_xyyaw=reference.gt_xyyaw,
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
            **dict(metadata or {}),
        },
        candidates=m.candidates,
    )
