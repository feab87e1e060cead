"""Run policies on the same observations and score them: :func:`compare`, :func:`run_policy`, :class:`Comparison`."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError, DataError
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.observe import observe, observe_log
from vprfuse.fusion.core.policies import get_policy, policy_set
from vprfuse.fusion.evaluation import metrics as fm
from vprfuse.integrity.monitor import Monitor

__all__ = [
    "EXTRA_COLUMNS",
    "METRIC_COLUMNS",
    "SOLVER_KEYS",
    "Comparison",
    "PolicyResult",
    "compare",
    "compare_pair",
    "markdown_table",
    "run_policy",
    "solver_info",
]

#: The main columns of a comparison, in table order.
METRIC_COLUMNS = (
    "along_track_mean_m",
    "along_track_median_m",
    "along_track_max_m",
    "ape_rmse_m",
    "precision",
    "recall",
    "localized_fraction",
)
#: Further columns of ``comparison.csv`` / ``metrics.json``.
EXTRA_COLUMNS = (
    "strict_precision",
    "cross_track_mean_m",
    "fix_precision",
    "fix_recall",
    "fix_query_recall",
    "position_sigma_median_m",
    "within_3_sigma",
    "rpe_10m_rmse_m",
    "rpe_100m_rmse_m",
    "gate_accepted_share",
    "wall_s",
)
#: Path distances (m) of the relative pose error beside APE: ``rpe_<d>m_rmse_m`` (:func:`fm.rpe_per_distance`).
RPE_DELTAS_M = (10.0, 100.0)


#: Solver diagnostics of :attr:`Estimate.info` that ``metrics.json`` carries per policy (where the back end has them).
SOLVER_KEYS = (
    "init",
    "iterations",
    "converged",
    "objective",
    "start_cost",
    "final_cost",
    "kept",
    "segments",
    "fixes_outside_bound",
    "odometry_bias",
    "chi2_rejected",
    "chi2_breakdown",
    "chi2_suspended",
    "backfilled_frames",
)


def solver_info(est: Estimate) -> dict[str, Any]:
    """The solver diagnostics of an estimate: :data:`SOLVER_KEYS` present in its info, and ``solver_events`` (the
    failures recovered from, each ``{stage, error, action}``)."""
    out = {k: est.info[k] for k in SOLVER_KEYS if k in est.info}
    out["solver_events"] = list(est.info.get("solver_events", []))
    return out


@dataclass
class PolicyResult:
    """One policy's estimate, its metrics and its per-frame along-track error (m, NaN where not localized).

    ``not_scored`` says why the metrics are empty (no ground truth, a query too short, nothing localized), or None.
    ``evaluated`` marks the frames every statistic is over (the scoring window, shape (N,)), None without ground
    truth; ``window`` describes it (:func:`scoring_window`).
    """

    estimate: Estimate
    metrics: dict[str, float]
    along_track_m: np.ndarray
    not_scored: str | None = None
    evaluated: np.ndarray | None = None
    window: dict[str, Any] | None = None


@dataclass
class Comparison:
    """Every policy's result on one (reference, query) pair."""

    obs: VPRObservations
    results: dict[str, PolicyResult] = field(default_factory=dict)

    def table(self) -> dict[str, dict[str, float]]:
        """``{policy: metrics}``."""
        return {name: r.metrics for name, r in self.results.items()}

    def markdown(self, columns: Sequence[str] = METRIC_COLUMNS) -> str:
        """The table as GitHub markdown."""
        return markdown_table(self.table(), columns)


def scoring_window(obs: VPRObservations, evaluated: np.ndarray, all_frames: bool) -> dict[str, Any]:
    """What ``metrics.json`` says of the frames scored: the rule, the first frame and its stamp, the count."""
    first = int(np.argmax(evaluated)) if evaluated.any() else len(obs)
    rule = (
        "every frame (as evo's APE on ground_truth.tum and the policy's TUM file)"
        if all_frames
        else "from the first HoQ decision, after about 10 m of wheel odometry (as the paper; --score-all-frames "
        "scores every frame)"
    )
    return {
        "rule": rule,
        "all_frames": bool(all_frames),
        "first_frame": first,
        "first_time_s": float(obs.times_s[first]) if first < len(obs) else None,
        "n_frames": int(evaluated.sum()),
    }


def run_policy(
    obs: VPRObservations,
    policy: str,
    mode: str = "smooth",
    config: LocalizerConfig | None = None,
    all_frames: bool = False,
) -> PolicyResult:
    """Localize with one policy and evaluate it (metrics need the query's ground truth).

    ``all_frames`` scores every frame instead of those from the first HoQ decision (the paper's window), so that
    APE agrees with evo's on the written TUM files.
    """
    est = localize(obs, policy, mode=mode, config=config)
    reason = fm.unscorable_reason(obs.odometer_m, obs.gt_xyyaw is not None)
    share = gate_accepted_share(obs, policy, est.mode or mode)
    if obs.gt_xyyaw is None:
        m = {"localized_fraction": float(np.mean(est.localized)), "wall_s": est.info.get("wall_s", np.nan)}
        return PolicyResult(est, m | {"gate_accepted_share": share}, np.full(len(obs), np.nan), reason)
    # One along-track form for every policy, so HoQ's reference indices and graph poses compare like for like.
    frames = fm.evaluate_frames(est, obs, along_track="polyline")
    if all_frames:
        frames = dataclasses.replace(frames, evaluated=np.ones(len(obs), dtype=bool))
        reason = None if len(obs) else reason
    m = fm.summarize([frames])
    scored = frames.evaluated & frames.localized
    for delta in RPE_DELTAS_M:
        rpe = fm.rpe_per_distance(est.xyyaw[scored], obs.gt_xyyaw[scored], delta)
        m[f"rpe_{delta:g}m_rmse_m"] = rpe["rmse"]
    m["gate_accepted_share"] = share
    m["wall_s"] = float(est.info.get("wall_s", np.nan))
    if reason is None and not m["n_localized"]:
        reason = f"policy {policy!r} localized none of the {int(m['n_frames'])} evaluated frames"
    window = scoring_window(obs, frames.evaluated, all_frames)
    return PolicyResult(est, m, frames.along_track_m, reason, frames.evaluated, window)


def gate_accepted_share(obs: VPRObservations, policy: str, mode: str) -> float:
    """Share of the log's matches that ``policy``'s gate accepts as a run in ``mode`` reads it; NaN for a policy
    that gates on nothing or on the ground truth."""
    gate = get_policy(policy).gate
    if gate is None or gate == "oracle" or gate not in obs.verdicts:
        return float("nan")
    return float(np.mean(obs.gate(gate, mode)))


def compare(
    obs: VPRObservations,
    policies: Sequence[str] | None = None,
    mode: str = "smooth",
    config: LocalizerConfig | None = None,
    progress: bool = True,
    all_frames: bool = False,
) -> Comparison:
    """Run ``policies`` (default: the ``"compare"`` set that can run in ``mode``) on the same observations
    (``all_frames``: score every frame, see :func:`run_policy`)."""
    if mode not in ("smooth", "causal"):
        raise ConfigError(f"compare: argument 'mode' must be 'smooth' or 'causal', got {mode!r}")
    if isinstance(policies, str):  # one name, not its letters
        policies = (policies,)
    policies = policy_set("compare", mode) if policies is None else tuple(policies)
    if not policies:
        raise ConfigError("policies: give at least one policy")
    out = Comparison(obs)
    for p in tqdm(policies, desc="policies", unit="policy", disable=not progress, leave=False):
        out.results[p] = run_policy(obs, p, mode=mode, config=config, all_frames=all_frames)
    return out


def compare_pair(
    reference: Traverse,
    query: Traverse,
    monitors: Mapping[str, Monitor | None],
    tolerance_m: float,
    policies: Sequence[str] | None = None,
    modes: Sequence[str] = ("smooth",),
    progress: bool = False,
    workers: int | None = None,
    allow_unrecorded: bool = False,
    standardise: bool = False,
    config: LocalizerConfig | None = None,
    all_frames: bool = False,
) -> dict[str, Comparison]:
    """Match a query against a reference once, then :func:`compare` the policies in each mode.

    The per-pair work of ``vprfuse compare`` (one mode) and ``vprfuse sweep`` (every mode of a manifest).

    Parameters
    ----------
    reference, query : Traverse
        With descriptors; the reference with ground-truth poses.
    monitors : mapping of str to Monitor
        Gates, as :func:`vprfuse.fusion.observe` takes them.
    tolerance_m : float
        Localization tolerance, metres.
    policies : sequence of str, optional
        Default: the ``"compare"`` set that can run in each mode.
    modes : sequence of {"smooth", "causal"}
    workers : int, optional
        Matching threads (default: every CPU this process may use); the result does not depend on it.
    allow_unrecorded : bool
        Accept monitors that carry no record of their training descriptor (see :func:`vprfuse.fusion.observe`).
    standardise : bool
        Standardised candidates for the topometric policies (see :func:`vprfuse.fusion.observe`).
    config : LocalizerConfig, optional
        The localizers' settings (default ``LocalizerConfig()``).
    all_frames : bool
        Score every frame instead of the paper's window (see :func:`run_policy`).

    Returns
    -------
    dict of str to Comparison
        One per mode, in the order given.

    Raises
    ------
    DataError
        The reference has no ground truth, or ``"oracle"`` is asked of a query without it.
    """
    if reference.gt_xyyaw is None:
        raise DataError(f"{reference.source}: the reference has no ground-truth poses; extract it with --gt-topic")
    obs = observe(
        reference,
        query,
        monitors,
        tolerance_m,
        progress=progress,
        workers=workers,
        allow_unrecorded=allow_unrecorded,
        standardise=standardise,
    )
    out = {}
    for mode in modes:
        names = policy_set("compare", mode) if policies is None else tuple(policies)
        if "oracle" in names and "oracle" not in obs.verdicts:
            raise DataError(
                f"{query.source}: policy 'oracle' needs the query's ground truth; extract it with --gt-topic"
            )
        out[mode] = compare(obs, names, mode=mode, config=config, progress=progress, all_frames=all_frames)
    return out


def compare_log(
    log: Any,
    monitors: Mapping[str, Monitor | None],
    policies: Sequence[str] | None = None,
    modes: Sequence[str] = ("smooth",),
    progress: bool = False,
    config: LocalizerConfig | None = None,
    all_frames: bool = False,
) -> dict[str, Comparison]:
    """:func:`compare_pair` for a matched log (:class:`~vprfuse.datasets.matched_log.MatchedLog`): its
    observations once (:func:`~vprfuse.fusion.core.observe.observe_log`), then the policies in each mode."""
    obs = observe_log(log, monitors)
    out = {}
    for mode in modes:
        names = policy_set("compare", mode) if policies is None else tuple(policies)
        if "oracle" in names and "oracle" not in obs.verdicts:
            raise DataError(f"{log.source}: policy 'oracle' needs the log's ground truth (ground_truth.tum)")
        out[mode] = compare(obs, names, mode=mode, config=config, progress=progress, all_frames=all_frames)
    return out


def markdown_table(
    rows: Mapping[str, Mapping[str, Any]], columns: Sequence[str], key: str = "policy", digits: int = 3
) -> str:
    """Format ``{row_name: {column: value}}`` as a GitHub markdown table (NaN as ``–``)."""

    def cell(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return "–" if not math.isfinite(float(v)) else f"{float(v):.{digits}f}"
        return str(v)

    lines = ["| " + " | ".join([key, *columns]) + " |", "|" + "---|" * (len(columns) + 1)]
    for name, r in rows.items():
        lines.append("| " + " | ".join([name, *(cell(r.get(c, float("nan"))) for c in columns)]) + " |")
    return "\n".join(lines)
