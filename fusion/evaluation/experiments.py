"""The paper's two experiments (Claxton et al. 2024, §IV; docs/paper.md §6, §7) and tables shaped like its Tables I–III.

Experiment 1 (single-query goal-zone missions) and Experiment 2 (History-of-Queries localization) compare the same
methods on the same test sets: ``vpr`` (accept every match), the naive distance thresholds ``np`` (N_P) and ``nr``
(N_R), the ``svm`` baseline and ``monitor`` (the MLP, "Ours"). Each runs at two levels:

* from :class:`~vprfuse.datasets.traverse.Traverse` pairs and a dict of
  :class:`~vprfuse.integrity.monitor.Monitor` objects
  (:func:`experiment_1`, :func:`experiment_2`): matching, labels and verdicts are computed here with
  :mod:`vprfuse.integrity.matching`;
* from ready :class:`~vprfuse.fusion.core.observations.VPRObservations` whose ``verdicts`` carry one gate per method
  (:func:`experiment_1_from_observations`, :func:`experiment_2_from_observations`).

:func:`evaluate_localizers` scores any ``{name: callable(obs) -> Estimate}`` on the same sets with
:func:`~vprfuse.fusion.evaluation.metrics.evaluate`,
so the factor-graph and Kalman localizers sit in the same tables as HoQ.

Deviations from the authors' code, all deliberate: missions are drawn from a seeded :class:`numpy.random.Generator`
(the authors' were unseeded); a mission that never flags arrival stores NaN (the code stores -1) and is excluded
from the error statistics as in the code.

One module, over 500 lines, because the two experiments share their test sets, methods and table shapes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vprfuse.datasets.traverse import Traverse, path_length_m
from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.hoq import localize_hoq_reference, nearest_value_index
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.observe import accept, observe
from vprfuse.fusion.core.policies import GATE_LABELS
from vprfuse.fusion.evaluation.metrics import FrameEvaluation, evaluate_frames, nearest_index, summarize
from vprfuse.integrity.checks import check_pair

__all__ = [
    "METHODS",
    "METHOD_LABELS",
    "ExperimentSet",
    "Mission",
    "MissionSet",
    "Experiment1Result",
    "Experiment2Result",
    "accept",
    "build_observations",
    "draw_mission",
    "evaluate_localizers",
    "experiment_1",
    "experiment_1_from_observations",
    "experiment_2",
    "experiment_2_from_observations",
    "exp1_table",
    "exp2_table",
    "format_markdown",
    "mission_set",
    "run_mission",
    "truncate_sets",
]

#: The paper's methods, in its column order: baseline VPR, N_P, N_R, SVM, Ours (MLP).
METHODS: tuple[str, ...] = ("vpr", "np", "nr", "svm", "monitor")
#: Column headings of the paper's tables.
METHOD_LABELS: dict[str, str] = GATE_LABELS
#: Conventional :class:`VPRObservations` gate names for the paper's methods (see ``observations.py``).


@dataclass
class ExperimentSet:
    """One test set: a reference and a query traverse (both with ground truth) and the localization tolerance.

    Any object with ``reference``, ``query`` and ``tolerance_m`` attributes (e.g.
    :class:`vprfuse.datasets.synthetic.TraversePair`) is accepted wherever an ``ExperimentSet`` is.
    """

    reference: Traverse
    query: Traverse
    tolerance_m: float


# ---------------------------------------------------------------------------------------------------------------------
# observations from traverses and monitors
# ---------------------------------------------------------------------------------------------------------------------
def _check_set(name: str, s: Any) -> tuple[Traverse, Traverse, float]:
    try:
        ref, qry, tol = s.reference, s.query, float(s.tolerance_m)
    except AttributeError:
        raise VprfuseError(f"experiments: set {name!r} must have 'reference', 'query' and 'tolerance_m'") from None
    check_pair(ref, qry, need_query_gt=True)
    if not (np.isfinite(tol) and tol > 0):
        raise VprfuseError(f"experiments: set {name!r}: tolerance_m must be a positive number of metres, got {tol}")
    return ref, qry, tol


def build_observations(
    reference: Traverse,
    query: Traverse,
    monitors: Mapping[str, Any],
    tolerance_m: float,
    comparison: str = "inclusive",
    primary: str = "monitor",
    name: str = "",
) -> VPRObservations:
    """Match a query against a reference and record every monitor's verdicts.

    Parameters
    ----------
    reference, query : Traverse
        With descriptors and ground truth (``reference.gt_xyyaw`` becomes ``ref_xyyaw``).
    monitors : dict of str to Monitor
        Gate name -> monitor; ``vpr`` (accept all) is always added; ``oracle`` holds the ground-truth labels
        (``<=`` tolerance).
    tolerance_m : float
        Localization tolerance, metres.
    comparison : str
        Threshold-monitor rule, see :func:`accept` (Experiment 1 ``"strict"``, Experiment 2 ``"inclusive"``).
    primary : str
        Method whose ``predict_proba`` fills ``probability`` (when present).
    name : str
        Set name for messages and metadata.

    Returns
    -------
    VPRObservations
    """
    return observe(
        reference,
        query,
        monitors,
        tolerance_m,
        comparison=comparison,
        primary=primary,
        metadata={"set": name, "comparison": comparison},
    )


def truncate_sets(reference: Traverse, query: Traverse, truncate_m: float = 5.0) -> tuple[Traverse, Traverse]:
    """Experiment 1's truncation (docs/paper.md §7): drop the reference's last ``truncate_m``, cut the query there.

    The reference keeps frames ``0..r`` with ``r = argmin|s_ref − (s_ref_end − truncate_m)|`` (ground-truth arc
    length). The query keeps frames ``0..q`` where ``q`` is the first query of its second half whose ground-truth
    nearest (truncated) reference frame is ``r``; if none is, the second-half query nearest reference ``r``.

    Returns
    -------
    reference, query : Traverse
        The truncated pair (metadata copied).
    """
    if truncate_m < 0 or not np.isfinite(truncate_m):
        raise VprfuseError(f"experiments: argument 'truncate_m' must be a non-negative length in m, got {truncate_m}")
    if reference.gt_xyyaw is None or query.gt_xyyaw is None:
        raise VprfuseError("experiments: truncating a pair needs the ground truth of both traverses")
    s_ref = path_length_m(reference.gt_xyyaw)
    r = int(np.argmin(np.abs(s_ref - (s_ref[-1] - truncate_m))))
    ref_t = reference.subset(slice(0, r + 1))
    half = len(query) // 2
    q_xy = query.gt_xyyaw[half:, :2]
    ref_gt = reference.gt_xyyaw[: r + 1]  # ref_t's ground truth
    nearest = nearest_index(q_xy, ref_gt[:, :2])
    hits = np.flatnonzero(nearest == r)
    if hits.size:
        q = half + int(hits[0])
    else:
        q = half + int(np.argmin(np.hypot(*(q_xy - ref_gt[r, :2]).T)))
    return ref_t, query.subset(slice(0, q + 1))


def _sets_items(sets: Mapping[str, Any] | Sequence[Any]) -> list[tuple[str, Any]]:
    if isinstance(sets, Mapping):
        items = list(sets.items())
    else:
        items = [(str(getattr(s, "name", f"set{i}")), s) for i, s in enumerate(sets)]
    if not items:
        raise VprfuseError("experiments: argument 'sets' is empty; give at least one test set")
    return [(str(k), v) for k, v in items]


# ---------------------------------------------------------------------------------------------------------------------
# Experiment 1: goal-zone missions with single-query decisions
# ---------------------------------------------------------------------------------------------------------------------
@dataclass
class Mission:
    """One Experiment-1 mission on one test set (indices into the truncated reference and query).

    Attributes
    ----------
    set_name : str
    length_m : float
        Slice length L, metres along the reference.
    iteration : int
    draws : int
        How many draws it took (up to ``max_draws``; the last one is kept even if impossible).
    ref_start, ref_end, qry_start, qry_end : int
    band : tuple of int
        Reference indices ``[lo, hi)`` meaning "not yet arrived": from 0.5 m behind the start to 0.1 m beyond the goal.
    impossible : bool
        No in-tolerance match among queries within ±0.5 m (query arc length) of ``qry_end``.
    mission_length_m : float
        ``s_ref[ref_end] − s_ref[ref_start]``.
    """

    set_name: str
    length_m: float
    iteration: int
    draws: int
    ref_start: int
    ref_end: int
    qry_start: int
    qry_end: int
    band: tuple[int, int]
    impossible: bool
    mission_length_m: float


@dataclass
class MissionSet:
    """What Experiment 1 needs of one (truncated) test set: arc lengths, positions, matches, labels and verdicts.

    Attributes
    ----------
    name : str
    s_ref, s_qry : ndarray, shape (n_ref,), (N,)
        Ground-truth arc lengths of the reference and the query, metres.
    ref_xy, qry_xy : ndarray, shape (n_ref, 2), (N, 2)
        Ground-truth positions, metres.
    match_index : ndarray of int, shape (N,)
    labels : ndarray of bool, shape (N,)
        Match in tolerance (reference-to-reference error ``<=`` tolerance, docs/paper.md §2).
    accepted : dict of str to ndarray of bool, shape (N,)
        Verdicts per method.
    """

    name: str
    s_ref: np.ndarray
    s_qry: np.ndarray
    ref_xy: np.ndarray
    qry_xy: np.ndarray
    match_index: np.ndarray
    labels: np.ndarray
    accepted: dict[str, np.ndarray]


def mission_set(name: str, obs: VPRObservations, methods: Sequence[str]) -> MissionSet:
    """The :class:`MissionSet` of one set of observations (``ref_xyyaw``/``gt_xyyaw`` = ground truth)."""
    if obs.gt_xyyaw is None:
        raise VprfuseError(f"experiments: set {name!r}: field 'gt_xyyaw' is missing; Experiment 1 needs ground truth")
    ref_xy, qry_xy = obs.ref_xyyaw[:, :2], obs.gt_xyyaw[:, :2]
    true_index = nearest_index(qry_xy, ref_xy)
    labels = np.hypot(*(ref_xy[true_index] - ref_xy[obs.match_index]).T) <= obs.tolerance_m  # docs/paper.md §2: <=
    return MissionSet(
        name=name,
        s_ref=path_length_m(ref_xy),
        s_qry=path_length_m(qry_xy),
        ref_xy=ref_xy,
        qry_xy=qry_xy,
        match_index=obs.match_index,
        labels=labels,
        accepted={m: obs.gate(m) for m in methods},
    )


def draw_mission(
    data: MissionSet,
    length_m: float,
    rng: np.random.Generator,
    iteration: int = 0,
    max_draws: int = 10,
    min_start_index: int = 100,
    goal_beyond_m: float = 0.1,
    start_behind_m: float = 0.5,
    impossible_window_m: float = 0.5,
) -> Mission:
    """Draw one mission (docs/paper.md §7), redrawing up to ``max_draws`` times while it is impossible.

    ``ref_start`` is uniform in ``[min_start_index, idx(s_end − (L + goal_beyond_m)))`` (``idx`` = nearest
    reference arc length), ``ref_end = idx(s_ref[ref_start] + L)``; the query frames are the ground-truth nearest
    to those references. The "not yet arrived" band is ``[idx(s_start − start_behind_m), idx(s_end +
    goal_beyond_m))``. A mission is impossible when no query within ``impossible_window_m`` of ``qry_end`` (query
    arc length, inclusive) has an in-tolerance match; the last draw is kept even then (flag set).
    """
    s_ref = data.s_ref
    hi = int(nearest_value_index(s_ref, np.array([s_ref[-1] - (length_m + goal_beyond_m)]))[0])
    if hi <= min_start_index:
        raise VprfuseError(
            f"experiments: set {data.name!r}: reference ({s_ref[-1]:.1f} m, {s_ref.size} frames) too short for a "
            f"{length_m} m mission starting at frame >= {min_start_index}"
        )
    mission = None
    for draw in range(1, max_draws + 1):
        ref_start = int(rng.integers(min_start_index, hi))  # upper bound exclusive, as np.random.randint
        s0 = s_ref[ref_start]
        ref_end, lo_band = (int(i) for i in nearest_value_index(s_ref, np.array([s0 + length_m, s0 - start_behind_m])))
        ref_end_s = s_ref[ref_end]
        hi_band = int(nearest_value_index(s_ref, np.array([ref_end_s + goal_beyond_m]))[0])
        qry_start, qry_end = (int(i) for i in nearest_index(data.ref_xy[[ref_start, ref_end]], data.qry_xy))
        near_goal = np.abs(data.s_qry - data.s_qry[qry_end]) <= impossible_window_m
        impossible = not bool(np.any(data.labels[near_goal]))
        mission = Mission(
            set_name=data.name,
            length_m=float(length_m),
            iteration=iteration,
            draws=draw,
            ref_start=ref_start,
            ref_end=ref_end,
            qry_start=qry_start,
            qry_end=qry_end,
            band=(lo_band, hi_band),
            impossible=impossible,
            mission_length_m=float(ref_end_s - s0),
        )
        if not impossible:
            break
    assert mission is not None
    return mission


def run_mission(
    mission: Mission,
    match_index: np.ndarray,
    accepted: np.ndarray,
    s_qry: np.ndarray,
    assess_tolerance_m: float = 0.5,
) -> dict[str, Any]:
    """Drive one mission with one method's verdicts (docs/paper.md §7).

    Arrival is flagged at the first query ``q >= qry_start`` whose match is accepted and whose matched reference
    index lies outside the band ``[lo, hi)`` (at or beyond 0.1 m past the goal — the code's sign, the paper says
    10 cm before — or behind the start: a wrong match anywhere else also "arrives"). Goal error =
    ``|(s_qry[q] − s_qry[qry_start]) − mission_length|``; success = arrival and goal error < ``assess_tolerance_m``.

    Returns
    -------
    dict
        ``goal_found`` (bool), ``arrival_index`` (int, -1 if never), ``goal_error_m`` (float, NaN if never),
        ``success`` (bool).
    """
    lo, hi = mission.band
    m = match_index[mission.qry_start :]
    hit = accepted[mission.qry_start :] & ((m < lo) | (m >= hi))
    if not hit.any():
        return {"goal_found": False, "arrival_index": -1, "goal_error_m": float("nan"), "success": False}
    q = mission.qry_start + int(np.argmax(hit))
    err = abs((s_qry[q] - s_qry[mission.qry_start]) - mission.mission_length_m)
    return {
        "goal_found": True,
        "arrival_index": q,
        "goal_error_m": float(err),
        "success": bool(err < assess_tolerance_m),
    }


@dataclass
class Experiment1Result:
    """Missions and their outcomes: one record per (mission, method).

    Attributes
    ----------
    missions : list of Mission
    records : list of dict
        Keys ``set``, ``length_m``, ``iteration``, ``method``, ``impossible``, ``goal_found``, ``arrival_index``,
        ``goal_error_m`` (NaN where not found), ``success``.
    methods : tuple of str
    seed : int or None
    """

    missions: list[Mission]
    records: list[dict[str, Any]]
    methods: tuple[str, ...]
    seed: int | None = None

    def table(self, by: str = "aggregate") -> list[dict[str, Any]]:
        """See :func:`exp1_table`."""
        return exp1_table(self, by=by)


def experiment_1_from_observations(
    observations: Mapping[str, VPRObservations],
    methods: Sequence[str] = METHODS,
    slice_lengths_m: Iterable[float] = (5.0, 10.0, 25.0, 50.0),
    iterations: int = 50,
    seed: int | np.random.Generator = 0,
    max_draws: int = 10,
    min_start_index: int = 100,
    assess_tolerance_m: float = 0.5,
) -> Experiment1Result:
    """Experiment 1 on ready (already truncated) observations, one gate per method in ``obs.verdicts``.

    Missions are drawn once per (set, L, iteration) from one seeded generator, in that order, and every method
    drives the same missions.

    Parameters
    ----------
    observations : dict of str to VPRObservations
        Per test set; ``ref_xyyaw`` and ``gt_xyyaw`` are the reference and query ground truth.
    methods : sequence of str
        Gate names to compare (default the paper's five).
    slice_lengths_m : iterable of float
        Mission lengths L, metres.
    iterations : int
        Missions per (set, L).
    seed : int or Generator
        Mission sampling seed.
    max_draws, min_start_index, assess_tolerance_m
        Redraws against impossible missions (10), first allowed start frame (100 ≈ 5 m at 10 Hz, 0.5 m/s) and
        the success tolerance (0.5 m, both environments).
    """
    if iterations < 1:
        raise VprfuseError(f"experiments: argument 'iterations' must be >= 1, got {iterations}")
    lengths = [float(v) for v in slice_lengths_m]
    if not lengths or any(not (np.isfinite(v) and v > 0) for v in lengths):
        raise VprfuseError(f"experiments: argument 'slice_lengths_m' must be positive lengths in m, got {lengths}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    methods = tuple(methods)
    missions: list[Mission] = []
    records: list[dict[str, Any]] = []
    for name, obs in _sets_items(observations):
        data = mission_set(name, obs, methods)
        for length in lengths:
            for it in range(iterations):
                mission = draw_mission(data, length, rng, it, max_draws, min_start_index)
                missions.append(mission)
                for method in methods:
                    out = run_mission(mission, data.match_index, data.accepted[method], data.s_qry, assess_tolerance_m)
                    records.append(
                        {
                            "set": name,
                            "length_m": length,
                            "iteration": it,
                            "method": method,
                            "impossible": mission.impossible,
                            **out,
                        }
                    )
    return Experiment1Result(missions, records, methods, seed if isinstance(seed, int) else None)


def experiment_1(
    sets: Mapping[str, Any] | Sequence[Any],
    monitors: Mapping[str, Any],
    slice_lengths_m: Iterable[float] = (5.0, 10.0, 25.0, 50.0),
    iterations: int = 50,
    seed: int = 0,
    truncate_m: float = 5.0,
    **kwargs: Any,
) -> Experiment1Result:
    """Experiment 1 from traverses: truncate each test set, match, gate (thresholds strict ``<``), run missions.

    Parameters
    ----------
    sets : dict of name to ExperimentSet (or a sequence of them)
    monitors : dict of method name to Monitor
        e.g. ``{"np": ..., "nr": ..., "svm": ..., "monitor": ...}``; ``vpr`` is added.
    slice_lengths_m, iterations, seed
        See :func:`experiment_1_from_observations` (other keyword arguments are passed on to it).
    truncate_m : float
        Reference truncation, metres (docs/paper.md §7: 5).
    """
    observations = {}
    for name, s in _sets_items(sets):
        ref, qry, tol = _check_set(name, s)
        ref_t, qry_t = truncate_sets(ref, qry, truncate_m)
        observations[name] = build_observations(ref_t, qry_t, monitors, tol, comparison="strict", name=name)
    methods = ("vpr", *[m for m in monitors if m != "vpr"])
    return experiment_1_from_observations(observations, methods, slice_lengths_m, iterations, seed, **kwargs)


def _stats_row(values: np.ndarray) -> tuple[float, float, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    return float(v.mean()), float(np.median(v)), float(v.max())


def exp1_table(result: Experiment1Result, by: str = "aggregate") -> list[dict[str, Any]]:
    """Table I as data: per group, rows ``M.C. (%)``, ``Mean (m)``, ``Median (m)``, ``Maximum (m)``.

    M.C. = share of all missions (impossible ones included) that succeeded; goal-error statistics over missions
    that flagged arrival.

    Parameters
    ----------
    result : Experiment1Result
    by : {"aggregate", "set", "length"}
        Pool everything, or one block per test set, or per slice length.

    Returns
    -------
    list of dict
        Rows with ``group``, ``metric`` and one value per method.
    """
    keys = {"aggregate": None, "set": "set", "length": "length_m"}
    if by not in keys:
        raise VprfuseError(f"experiments: argument 'by' must be one of {sorted(keys)}, got {by!r}")
    recs = result.records
    key = keys[by]
    groups = ["aggregate"] if key is None else list(dict.fromkeys(r[key] for r in recs))
    rows: list[dict[str, Any]] = []
    for g in groups:
        sel = recs if key is None else [r for r in recs if r[key] == g]
        block: dict[str, dict[str, Any]] = {
            metric: {"group": str(g), "metric": metric} for metric in ("M.C. (%)", "Mean (m)", "Median (m)")
        }
        block["Maximum (m)"] = {"group": str(g), "metric": "Maximum (m)"}
        for method in result.methods:
            mine = [r for r in sel if r["method"] == method]
            success = np.array([r["success"] for r in mine], dtype=bool)
            err = np.array([r["goal_error_m"] for r in mine], dtype=np.float64)
            mean, median, mx = _stats_row(err)
            block["M.C. (%)"][method] = 100.0 * success.mean() if success.size else float("nan")
            block["Mean (m)"][method] = mean
            block["Median (m)"][method] = median
            block["Maximum (m)"][method] = mx
        rows.extend(block.values())
    return rows


# ---------------------------------------------------------------------------------------------------------------------
# Experiment 2: History-of-Queries localization
# ---------------------------------------------------------------------------------------------------------------------
@dataclass
class Experiment2Result:
    """Per-set and pooled metrics (:func:`vprfuse.fusion.evaluation.metrics.evaluate` dicts) per method or localizer.

    Attributes
    ----------
    per_set : dict of set name to dict of column name to metrics dict
    aggregate : dict of column name to metrics dict
        Pooled over all sets: errors over all localized decision frames, precision/recall from summed counts.
    columns : tuple of str
    frames : dict of set name to dict of column name to FrameEvaluation
        Per-frame results, for plots.
    """

    per_set: dict[str, dict[str, dict[str, float]]]
    aggregate: dict[str, dict[str, float]]
    columns: tuple[str, ...]
    frames: dict[str, dict[str, FrameEvaluation]] = field(default_factory=dict)

    def table(self, which: str = "both", by: str = "aggregate") -> list[dict[str, Any]]:
        """See :func:`exp2_table`."""
        return exp2_table(self, which=which, by=by)


def _pool(
    frames: dict[str, dict[str, FrameEvaluation]], columns: Sequence[str]
) -> tuple[dict[str, dict[str, dict[str, float]]], dict[str, dict[str, float]]]:
    per_set = {s: {c: summarize([fe[c]]) for c in columns} for s, fe in frames.items()}
    aggregate = {c: summarize([fe[c] for fe in frames.values()]) for c in columns}
    return per_set, aggregate


def experiment_2_from_observations(
    observations: Mapping[str, VPRObservations],
    methods: Sequence[str] = METHODS,
    history_m: float = 1.5,
    start_m: float = 10.0,
    localizers: Mapping[str, Callable[[VPRObservations], Estimate]] | None = None,
) -> Experiment2Result:
    """Experiment 2: HoQ (the authors' reference implementation) gated by every method, on ready observations.

    Errors use the authors' index form ``|s_ref[true] − s_ref[est]|``; precision/recall are the paper's (§6.8).
    Extra ``localizers`` are scored on the same sets and frames (along-track form chosen by
    :func:`vprfuse.fusion.evaluation.metrics.evaluate`'s ``"auto"``) and appear as further columns.
    """
    methods = tuple(methods)
    extra = dict(localizers or {})
    clash = set(methods) & set(extra)
    if clash:
        raise VprfuseError(f"experiments: localizer names {sorted(clash)} clash with method names")
    frames: dict[str, dict[str, FrameEvaluation]] = {}
    for name, obs in _sets_items(observations):
        fe: dict[str, FrameEvaluation] = {}
        for method in methods:
            est = localize_hoq_reference(obs, gate=method, history_m=history_m, start_m=start_m)
            fe[method] = evaluate_frames(est, obs, history_m, start_m, gate=method, along_track="index")
        for loc_name, fn in extra.items():
            fe[loc_name] = evaluate_frames(fn(obs), obs, history_m, start_m, along_track="auto")
        frames[name] = fe
    columns = (*methods, *extra)
    per_set, aggregate = _pool(frames, columns)
    return Experiment2Result(per_set, aggregate, columns, frames)


def experiment_2(
    sets: Mapping[str, Any] | Sequence[Any],
    monitors: Mapping[str, Any],
    history_m: float = 1.5,
    start_m: float = 10.0,
    localizers: Mapping[str, Callable[[VPRObservations], Estimate]] | None = None,
) -> Experiment2Result:
    """Experiment 2 from traverses: full sets (no truncation), thresholds inclusive ``<=``, HoQ per method."""
    observations = {}
    for name, s in _sets_items(sets):
        ref, qry, tol = _check_set(name, s)
        observations[name] = build_observations(ref, qry, monitors, tol, comparison="inclusive", name=name)
    methods = ("vpr", *[m for m in monitors if m != "vpr"])
    return experiment_2_from_observations(observations, methods, history_m, start_m, localizers)


def evaluate_localizers(
    observations: Mapping[str, VPRObservations],
    localizers: Mapping[str, Callable[[VPRObservations], Estimate]],
    history_m: float = 1.5,
    start_m: float = 10.0,
) -> Experiment2Result:
    """Score any localizers ``{name: callable(obs) -> Estimate}`` on the same sets with the metrics module.

    Returns the same structure as Experiment 2 (per set and pooled), one column per localizer.
    """
    if not localizers:
        raise VprfuseError("experiments: argument 'localizers' is empty; give at least one {name: callable}")
    return experiment_2_from_observations(observations, (), history_m, start_m, localizers)


_EXP2_ROWS = {
    "error": (("Mean (m)", "along_track_mean_m", 1.0), ("Median (m)", "along_track_median_m", 1.0)),
    "error_max": (("Maximum (m)", "along_track_max_m", 1.0),),
    "pr": (("Precision (%)", "precision", 100.0), ("Recall (%)", "recall", 100.0)),
}


def exp2_table(result: Experiment2Result, which: str = "both", by: str = "aggregate") -> list[dict[str, Any]]:
    """Tables II (``which="error"``: mean/median/max along-track error) and III (``"pr"``: precision/recall, %).

    Parameters
    ----------
    result : Experiment2Result
    which : {"error", "pr", "both"}
    by : {"aggregate", "set"}

    Returns
    -------
    list of dict
        Rows with ``group``, ``metric`` and one value per column of ``result``.
    """
    spec = {
        "error": _EXP2_ROWS["error"] + _EXP2_ROWS["error_max"],
        "pr": _EXP2_ROWS["pr"],
        "both": _EXP2_ROWS["error"] + _EXP2_ROWS["error_max"] + _EXP2_ROWS["pr"],
    }
    if which not in spec:
        raise VprfuseError(f"experiments: argument 'which' must be one of {sorted(spec)}, got {which!r}")
    if by == "aggregate":
        blocks = {"aggregate": result.aggregate}
    elif by == "set":
        blocks = result.per_set
    else:
        raise VprfuseError(f"experiments: argument 'by' must be 'aggregate' or 'set', got {by!r}")
    rows = []
    for group, cols in blocks.items():
        for label, key, scale in spec[which]:
            row: dict[str, Any] = {"group": group, "metric": label}
            for c in result.columns:
                row[c] = scale * cols[c][key]
            rows.append(row)
    return rows


def format_markdown(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str] | None = None,
    labels: Mapping[str, str] | None = None,
    digits: int = 2,
) -> str:
    """A markdown table of :func:`exp1_table`/:func:`exp2_table` rows: ``| group | metric | VPR | N_P | ... |``.

    Parameters
    ----------
    rows : sequence of dict
    columns : sequence of str, optional
        Value columns in order; default every key after ``group``/``metric`` of the first row.
    labels : dict, optional
        Column headings; default :data:`METHOD_LABELS` (other names as given).
    digits : int
        Decimals; NaN prints as ``–``.
    """
    if not rows:
        return ""
    if columns is None:
        columns = [k for k in rows[0] if k not in ("group", "metric")]
    heads = {**METHOD_LABELS, **(labels or {})}
    out = ["| | | " + " | ".join(heads.get(c, c) for c in columns) + " |"]
    out.append("|---|---|" + "---:|" * len(columns))
    last_group = None
    for r in rows:
        g = r.get("group", "")
        cells = []
        for c in columns:
            v = r.get(c, float("nan"))
            cells.append("–" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{float(v):.{digits}f}")
        out.append(f"| {g if g != last_group else ''} | {r.get('metric', '')} | " + " | ".join(cells) + " |")
        last_group = g
    return "\n".join(out)
