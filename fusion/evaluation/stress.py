"""When verification pays: a grid of operating conditions, each cell the best monitor-free policy, the best
monitor-aware one and the oracle.

Rows are observation sets (one world and query condition, with real VPR matches and a trained monitor's verdicts);
what varies between rows is the inlier share, the share of VPR matches in tolerance. Columns cross the VPR fix rate
(the log thinned to ``r`` Hz with :meth:`VPRObservations.subset`) with the odometry quality (the recorded odometry,
or odometry re-simulated from ground truth with a scale error and a heading bias), once per mode. The candidates are
the policy registry's ``"stress"`` set, split by :attr:`Policy.uses_monitor`: monitor-free (``ungated``,
``robust:*``, ``gnc``, ``topo:vpr``), monitor-aware (``gated``, ``soft``, ``gated+cauchy``, ``topo``, ...) and
``oracle``. Each cell ranks them by mean along-track error over localized frames, among those that localize at least
half of the frames.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from vprfuse.datasets.synthetic import simulate_wheel_odometry
from vprfuse.errors import ConfigError, DataError
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.core.policies import MODES, get_policy, policy_set
from vprfuse.fusion.evaluation.compare import markdown_table, run_policy

__all__ = [
    "ODOMETRY",
    "RATES_HZ",
    "OdometryQuality",
    "StressCell",
    "at_rate",
    "best_pair",
    "cell_from_dict",
    "cell_observations",
    "stress_matrix",
    "stress_table",
    "with_odometry",
]

#: VPR fix rates of the matrix, Hz (the synthetic worlds record at 10 Hz).
RATES_HZ: tuple[float, ...] = (10.0, 1.0, 0.2)

#: The metric cells are ranked by.
RANK_BY = "along_track_mean_m"
#: A candidate must localize at least this share of frames to be ranked (mean errors over a few frames would win);
#: where one side of a cell has none that do, both sides rank all theirs (:func:`best_pair`).
MIN_LOCALIZED = 0.5


@dataclass(frozen=True)
class OdometryQuality:
    """How the odometry of a cell is made.

    Parameters
    ----------
    name : str
    scale_error : float or None
        Distance scale error of re-simulated odometry (0.05 = wheels 5 % too large); ``None`` keeps the recorded
        odometry.
    heading_bias_rad_per_m : float
        Heading drift per metre driven, rad/m.
    yaw_scale_error : float
        Turn-rate scale error.
    """

    name: str
    scale_error: float | None = None
    heading_bias_rad_per_m: float = 0.0
    yaw_scale_error: float = 0.0


#: ``good``: the log's own odometry (synthetic worlds: 1-2 % scale error, 0.1-0.4 deg/m drift); ``poor``: 5 % scale
#: error and 0.01 rad/m (0.57 deg/m) heading bias.
ODOMETRY: dict[str, OdometryQuality] = {
    "good": OdometryQuality("good"),
    "poor": OdometryQuality("poor", scale_error=0.05, heading_bias_rad_per_m=0.01),
}


def at_rate(obs: VPRObservations, rate_hz: float) -> VPRObservations:
    """Every frame one period ``1 / rate_hz`` after the last one kept: VPR (and the graph's poses) at ``rate_hz``.

    A frame is kept once the period, less half the log's median frame interval (stamp jitter), has passed. A rate at
    or above the log's own returns ``obs`` unchanged.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"rate_hz must be a positive number of Hz, got {rate_hz!r}")
    t = obs.times_s
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    period = 1.0 / rate_hz - 0.5 * dt
    if period <= 0.5 * dt:
        return obs
    keep = [0]
    for i in range(1, len(t)):
        if t[i] - t[keep[-1]] >= period:
            keep.append(i)
    return obs.subset(np.asarray(keep))


def with_odometry(obs: VPRObservations, quality: OdometryQuality, seed: int = 0) -> VPRObservations:
    """``obs`` with its odometry replaced by one of ``quality`` re-simulated from the query's ground truth.

    Raises
    ------
    DataError
        The query has no ground truth to simulate from.
    """
    if quality.scale_error is None:
        return obs
    if obs.gt_xyyaw is None:
        raise DataError("observations: odometry quality needs the query's ground truth (field 'gt_xyyaw')")
    odom, _ = simulate_wheel_odometry(
        obs.gt_xyyaw,
        np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(11,))),
        scale_error=quality.scale_error,
        yaw_scale_error=quality.yaw_scale_error,
        heading_drift_rad_per_m=quality.heading_bias_rad_per_m,
    )
    return replace(obs, odom_xyyaw=odom, odom_covariance=None)


def cell_observations(
    obs: VPRObservations, row_index: int, rate_hz: float, odometry: str, seed: int = 0
) -> VPRObservations:
    """The log of one cell: row ``row_index``'s ``obs`` with odometry of quality ``odometry`` (a key of
    :data:`ODOMETRY`, re-simulated with seed ``seed + 1000 row_index``), thinned to ``rate_hz``."""
    return at_rate(with_odometry(obs, ODOMETRY[odometry], seed=seed + 1000 * row_index), rate_hz)


@dataclass
class StressCell:
    """One cell of the matrix: the best monitor-free and monitor-aware policies and the oracle.

    Errors are mean along-track errors over localized frames, metres; ``metrics`` holds every candidate's metrics.
    """

    row: str
    inlier_share: float
    tolerance_m: float
    rate_hz: float
    odometry: str
    mode: str
    best_free: str
    best_aware: str
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)

    def error_m(self, policy: str, metric: str = RANK_BY) -> float:
        """``metric`` of ``policy`` in this cell (default the mean along-track error, m)."""
        return float(self.metrics[policy][metric])

    @property
    def free_m(self) -> float:
        """Mean error of the best monitor-free policy, m."""
        return self.error_m(self.best_free)

    @property
    def aware_m(self) -> float:
        """Mean error of the best monitor-aware policy, m."""
        return self.error_m(self.best_aware)

    @property
    def oracle_m(self) -> float:
        """Mean error of the oracle (NaN when it was not a candidate), m."""
        return self.error_m("oracle") if "oracle" in self.metrics else float("nan")

    def misses(self, policy: str) -> bool:
        """True where ``policy``'s mean error exceeds the oracle's by more than the tolerance (a gross failure)."""
        return not self.error_m(policy) <= self.oracle_m + self.tolerance_m

    @property
    def gap_m(self) -> float:
        """How much the best monitor-free policy is worse than the best monitor-aware one, metres (> 0: it pays)."""
        return self.free_m - self.aware_m

    @property
    def column(self) -> str:
        """The heat map's column label: rate and odometry."""
        return f"{self.rate_hz:g} Hz, {self.odometry} odometry"

    def summary(self) -> dict[str, float | str]:
        """One flat row for tables, CSV and JSON."""
        return {
            "row": self.row,
            "inlier_share": self.inlier_share,
            "tolerance_m": self.tolerance_m,
            "rate_hz": self.rate_hz,
            "odometry": self.odometry,
            "mode": self.mode,
            "best_free": self.best_free,
            "free_mean_m": self.free_m,
            "free_max_m": self.error_m(self.best_free, "along_track_max_m"),
            "free_localized": self.error_m(self.best_free, "localized_fraction"),
            "best_aware": self.best_aware,
            "aware_mean_m": self.aware_m,
            "aware_max_m": self.error_m(self.best_aware, "along_track_max_m"),
            "aware_localized": self.error_m(self.best_aware, "localized_fraction"),
            "oracle_mean_m": self.oracle_m,
            "gap_m": self.gap_m,
        }


def cell_from_dict(d: Mapping[str, Any]) -> StressCell:
    """A cell back from its :meth:`StressCell.summary` plus ``"metrics"`` (what the benchmark's JSON holds)."""
    names = ("row", "inlier_share", "tolerance_m", "rate_hz", "odometry", "mode", "best_free", "best_aware")
    return StressCell(**{k: d[k] for k in names}, metrics=dict(d["metrics"]))


def best_pair(metrics: Mapping[str, Mapping[str, float]], free: Sequence[str], aware: Sequence[str]) -> tuple[str, str]:
    """The best monitor-free and monitor-aware candidates of a cell: least mean error among those localizing at
    least :data:`MIN_LOCALIZED` of the frames.

    Where one side has no such candidate, both sides rank all of theirs, so that the two bests are held to the same
    coverage rule (a side's partial-coverage best never meets only full-coverage rivals).
    """

    def key(p: str) -> float:
        v = float(metrics[p][RANK_BY])
        return v if math.isfinite(v) else math.inf

    def enough(names: Sequence[str]) -> list[str]:
        return [p for p in names if metrics[p].get("localized_fraction", 0.0) >= MIN_LOCALIZED]

    ranked_free, ranked_aware = enough(free), enough(aware)
    if not ranked_free or not ranked_aware:
        ranked_free, ranked_aware = list(free), list(aware)
    return min(ranked_free, key=key), min(ranked_aware, key=key)


def stress_matrix(
    rows: Mapping[str, VPRObservations],
    rates_hz: Sequence[float] = RATES_HZ,
    odometry: Sequence[str] = ("good", "poor"),
    modes: Sequence[str] = MODES,
    policies: Sequence[str] | None = None,
    config: LocalizerConfig | None = None,
    seed: int = 0,
    progress: bool = True,
) -> list[StressCell]:
    """Run the candidates on every row x rate x odometry x mode; one :class:`StressCell` per combination.

    Parameters
    ----------
    rows : mapping of str to VPRObservations
        The worlds, by row name; each needs ground truth, the ``"monitor"`` verdicts and the monitor's probability.
        A new kind of row (a long route, real data) is one more entry.
    rates_hz : sequence of float
        VPR fix rates, Hz.
    odometry : sequence of str
        Keys of :data:`ODOMETRY`.
    modes : sequence of str
        ``"smooth"``, ``"causal"``.
    policies : sequence of str, optional
        Candidates (default the registry's ``"stress"`` set); must hold at least one monitor-free and one
        monitor-aware policy. Those without a form for a mode are skipped there.
    config : LocalizerConfig, optional
    seed : int
        Seeds the re-simulated odometry.

    Returns
    -------
    list of StressCell
        Rows in the order given, then rates, odometry and modes.
    """
    names = tuple(policy_set("stress") if policies is None else policies)
    for q in odometry:
        if q not in ODOMETRY:
            raise ConfigError(f"odometry: unknown quality {q!r}; expected one of {', '.join(ODOMETRY)}")
    for m in modes:
        if m not in MODES:
            raise ConfigError(f"modes: expected smooth or causal, got {m!r}")
    free = [p for p in names if not get_policy(p).uses_monitor and get_policy(p).gate != "oracle"]
    aware = [p for p in names if get_policy(p).uses_monitor]
    if not free or not aware:
        raise ConfigError("policies: the stress matrix needs at least one monitor-free and one monitor-aware policy")
    for name, obs in rows.items():
        if obs.gt_xyyaw is None or "oracle" not in obs.verdicts:
            raise DataError(f"row {name!r}: the query has no ground truth; the stress matrix needs it for metrics")
    n_cells = len(rows) * len(rates_hz) * len(odometry) * len(modes)
    bar = tqdm(total=n_cells, desc="stress matrix", unit="cell", disable=not progress)
    cells = []
    for i_row, (row, obs) in enumerate(rows.items()):
        share = float(obs.verdicts["oracle"].mean())
        for hz in rates_hz:
            for q in odometry:
                cell_obs = cell_observations(obs, i_row, hz, q, seed)
                for mode in modes:
                    ok = [p for p in names if mode == "smooth" or mode in get_policy(p).modes]
                    metrics = {p: run_policy(cell_obs, p, mode=mode, config=config).metrics for p in ok}
                    best_free, best_aware = best_pair(
                        metrics, [p for p in free if p in metrics], [p for p in aware if p in metrics]
                    )
                    cell = StressCell(
                        row=row,
                        inlier_share=share,
                        tolerance_m=float(obs.tolerance_m),
                        rate_hz=float(hz),
                        odometry=q,
                        mode=mode,
                        best_free=best_free,
                        best_aware=best_aware,
                        metrics=metrics,
                    )
                    cells.append(cell)
                    bar.set_postfix_str(f"{row} {cell.column} {mode}: gap {cell.gap_m:.2f} m")
                    bar.update()
    bar.close()
    return cells


def stress_table(cells: Sequence[StressCell]) -> str:
    """The cells as one markdown table (means and maxima in metres)."""
    rows = {}
    for c in cells:
        s = c.summary()
        label = f"{c.row} ({c.inlier_share:.0%}) | {c.rate_hz:g} Hz | {c.odometry} | {c.mode}"
        skip = ("row", "inlier_share", "tolerance_m", "rate_hz", "odometry", "mode")
        rows[label] = {k: v for k, v in s.items() if k not in skip}
    cols = (
        "best_free",
        "free_mean_m",
        "free_max_m",
        "free_localized",
        "best_aware",
        "aware_mean_m",
        "aware_max_m",
        "aware_localized",
        "oracle_mean_m",
        "gap_m",
    )
    table = markdown_table(rows, cols, key="row (inlier share) | rate | odometry | mode", digits=2)
    # the key column holds four columns: widen the header separator to match
    lines = table.splitlines()
    lines[1] = "|---|---|---|---|" + "---|" * len(cols)
    return "\n".join(lines)
