"""Library entry points behind ``vprfuse smooth`` and ``vprfuse compare``: run policies, write every output.

The CLI only parses arguments and calls these, so a notebook can do exactly what the command line does.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from vprfuse.errors import VprfuseError
from vprfuse.datasets.traverse import path_length_m
from vprfuse.fusion.evaluation import metrics as fm
from vprfuse.fusion.app import plots
from vprfuse.fusion.core.localize import DEFAULT_COMPARE, localize_any
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.app.outputs import atomic_output_dir, markdown_table, write_csv, write_json, write_table_csv

#: Columns of ``comparison.csv`` / ``metrics.json`` in the order the issue asks for, then the extra ones.
METRIC_COLUMNS = (
    "along_track_mean_m",
    "along_track_median_m",
    "along_track_max_m",
    "ape_rmse_m",
    "precision",
    "recall",
    "localized_fraction",
)
EXTRA_COLUMNS = ("strict_precision", "cross_track_mean_m", "fix_precision", "fix_recall", "wall_s")


@dataclass
class PolicyResult:
    """One policy's estimate, its metrics and its per-frame along-track error (m, NaN where not localized)."""

    estimate: Estimate
    metrics: dict[str, float]
    along_track_m: np.ndarray


@dataclass
class Comparison:
    """Every policy's result on one (reference, query) pair."""

    obs: VPRObservations
    results: dict[str, PolicyResult] = field(default_factory=dict)

    def table(self) -> dict[str, dict[str, float]]:
        return {name: r.metrics for name, r in self.results.items()}

    def markdown(self, columns: Sequence[str] = METRIC_COLUMNS) -> str:
        return markdown_table(self.table(), columns)


def run_policy(obs: VPRObservations, policy: str, mode: str = "smooth") -> PolicyResult:
    """Localize with one policy and evaluate it (metrics need the query's ground truth)."""
    est = localize_any(obs, policy, mode=mode)
    if obs.gt_xyyaw is None:
        m = {"localized_fraction": float(np.mean(est.localized)), "wall_s": est.info.get("wall_s", np.nan)}
        return PolicyResult(est, m, np.full(len(obs), np.nan))
    # One along-track form for every policy, so HoQ's reference indices and graph poses compare like for like.
    m = fm.evaluate(est, obs, along_track="polyline")
    m["wall_s"] = float(est.info.get("wall_s", np.nan))
    frames = fm.evaluate_frames(est, obs, along_track="polyline")
    return PolicyResult(est, m, frames.along_track_m)


def compare(
    obs: VPRObservations, policies: Sequence[str] = DEFAULT_COMPARE, mode: str = "smooth", progress: bool = True
) -> Comparison:
    """Run ``policies`` on the same observations."""
    if not policies:
        raise VprfuseError("--policies: give at least one policy")
    out = Comparison(obs)
    for p in tqdm(policies, desc="policies", unit="policy", disable=not progress, leave=False):
        out.results[p] = run_policy(obs, p, mode=mode)
    return out


def frames_columns(obs: VPRObservations, result: PolicyResult) -> dict[str, Any]:
    """The per-frame table of ``frames.csv``."""
    est = result.estimate
    n = len(obs)
    gt = obs.gt_xyyaw if obs.gt_xyyaw is not None else np.full((n, 3), np.nan)
    prob = obs.probability if obs.probability is not None else np.full(n, np.nan)
    accepted = obs.verdicts.get("monitor", np.ones(n, bool))
    return {
        "time_s": obs.times_s,
        "match_index": obs.match_index,
        "match_distance": obs.match_distance,
        "probability": prob,
        "accepted": accepted,
        "est_x_m": est.xyyaw[:, 0],
        "est_y_m": est.xyyaw[:, 1],
        "est_yaw_rad": est.xyyaw[:, 2],
        "localized": est.localized,
        "gt_x_m": gt[:, 0],
        "gt_y_m": gt[:, 1],
        "gt_yaw_rad": gt[:, 2],
        "along_track_error_m": result.along_track_m,
    }


def _along_query_m(obs: VPRObservations) -> np.ndarray:
    return path_length_m(obs.gt_xyyaw) if obs.gt_xyyaw is not None else obs.odometer_m


def write_smooth(
    out_dir: str | os.PathLike[str], obs: VPRObservations, result: PolicyResult, force: bool = False
) -> Path:
    """Write ``trajectory.tum``, ``frames.csv``, ``metrics.json`` and ``figures/*.png`` for one policy."""
    with atomic_output_dir(out_dir, force=force) as tmp:
        fm.write_tum(tmp / "trajectory.tum", result.estimate)
        write_csv(tmp / "frames.csv", frames_columns(obs, result))
        write_json(
            tmp / "metrics.json",
            {
                "policy": result.estimate.policy,
                "mode": result.estimate.mode,
                "metrics": result.metrics,
                "metadata": obs.metadata,
            },
        )
        figs = tmp / "figures"
        figs.mkdir()
        name = result.estimate.policy
        plots.plot_trajectories(
            figs / "trajectory.png",
            obs.ref_xyyaw[:, :2],
            {name: estimate_xy(result.estimate)},
            None if obs.gt_xyyaw is None else obs.gt_xyyaw[:, :2],
        )
        if obs.gt_xyyaw is not None:
            errs = {name: result.along_track_m}
            plots.plot_error_along_path(figs / "error_along_path.png", _along_query_m(obs), errs, obs.tolerance_m)
            plots.plot_error_cdf(figs / "error_cdf.png", errs, obs.tolerance_m)
    return Path(out_dir)


def write_comparison(
    out_dir: str | os.PathLike[str], comparison: Comparison, force: bool = False, extra: Mapping[str, Any] | None = None
) -> Path:
    """Write ``metrics.json``, ``comparison.csv``, ``comparison.md``, per-policy TUM files and the figures."""
    obs = comparison.obs
    with atomic_output_dir(out_dir, force=force) as tmp:
        columns = METRIC_COLUMNS + EXTRA_COLUMNS
        table = {p: {k: m.get(k) for k in columns} for p, m in comparison.table().items()}
        write_json(tmp / "metrics.json", table)
        write_table_csv(tmp / "comparison.csv", table)
        (tmp / "comparison.md").write_text(comparison.markdown() + "\n")
        traj = tmp / "trajectories"
        traj.mkdir()
        for p, r in comparison.results.items():
            fm.write_tum(traj / f"{_safe(p)}.tum", r.estimate)
        if extra:
            write_json(tmp / "run.json", dict(extra) | {"metadata": obs.metadata})
        figs = tmp / "figures"
        figs.mkdir()
        plots.plot_trajectories(
            figs / "trajectories.png",
            obs.ref_xyyaw[:, :2],
            {p: estimate_xy(r.estimate) for p, r in comparison.results.items()},
            None if obs.gt_xyyaw is None else obs.gt_xyyaw[:, :2],
        )
        if obs.gt_xyyaw is not None:
            errs = {p: r.along_track_m for p, r in comparison.results.items()}
            plots.plot_error_along_path(figs / "error_along_path.png", _along_query_m(obs), errs, obs.tolerance_m)
            plots.plot_error_cdf(figs / "error_cdf.png", errs, obs.tolerance_m)
            if obs.probability is not None and "oracle" in obs.verdicts:
                others = {k: v for k, v in obs.verdicts.items() if k in ("svm", "np", "nr")}
                plots.plot_precision_recall(figs / "monitor_pr.png", obs.probability, obs.verdicts["oracle"], others)
    return Path(out_dir)


def estimate_xy(est: Estimate) -> np.ndarray:
    """Estimated positions (m), shape (N, 2), NaN where not localized (gaps in plots)."""
    xy = est.xyyaw[:, :2].copy()
    xy[~est.localized] = np.nan
    return xy


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
