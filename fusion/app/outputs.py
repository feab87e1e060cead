"""Every file vprfuse's application writes: run folders (TUM, CSV, JSON, figures), each whole or not at all.

The library core returns arrays and tables; this module alone turns them into files that other tools read: TUM
trajectories for evo, CSV and JSON for notebooks and spreadsheets, PNG figures.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vprfuse.datasets.traverse import path_length_m
from vprfuse.errors import ConfigError, DataError
from vprfuse.fileio import atomic_dir, atomic_file
from vprfuse.fusion.app import plots
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.evaluation.compare import EXTRA_COLUMNS, METRIC_COLUMNS, Comparison, PolicyResult, solver_info


def check_new_output(path: str | os.PathLike[str], force: bool = False, what: str = "directory") -> Path:
    """Raise :class:`VprfuseError` when ``path`` exists and ``force`` is not set; callers check before long work."""
    out = Path(path)
    if out.exists() and not force:
        raise ConfigError(f"{out}: output {what} already exists; choose another --out or pass --force")
    return out


@contextlib.contextmanager
def atomic_output_dir(out_dir: str | os.PathLike[str], force: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``out_dir`` to write into; rename it to ``out_dir`` only on success.

    An interrupted or failed run removes the temporary folder, so ``out_dir`` never holds half-written output.
    An existing ``out_dir`` is an error unless ``force`` (then it is replaced once the new output is complete).
    """
    out = check_new_output(out_dir, force)
    with atomic_dir(out, replace=force) as tmp:
        yield tmp


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, NaN/inf to None."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON (NaN becomes null)."""
    path = Path(path)
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(_clean(obj), indent=2, sort_keys=False) + "\n")
    return path


def write_csv(path: str | os.PathLike[str], columns: Mapping[str, Sequence[Any] | np.ndarray]) -> Path:
    """Write equal-length columns as a CSV with a header row; floats with 9 significant digits."""
    path = Path(path)
    names = list(columns)
    cols = [np.asarray(columns[k]) for k in names]
    n = len(cols[0]) if cols else 0
    if any(len(c) != n for c in cols):
        raise ValueError("write_csv: columns differ in length")

    def fmt(v: Any) -> str:
        if isinstance(v, (bool, np.bool_)):
            return str(int(v))
        if isinstance(v, (float, np.floating)):
            return "" if not math.isfinite(float(v)) else f"{float(v):.9g}"
        return str(v)

    with atomic_file(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(n):
            w.writerow([fmt(c[i]) for c in cols])
    return path


def write_table_csv(path: str | os.PathLike[str], rows: Mapping[str, Mapping[str, Any]], key: str = "policy") -> Path:
    """Write ``{row_name: {column: value}}`` as a CSV with the row name in the first column."""
    cols: list[str] = []
    for r in rows.values():
        cols += [c for c in r if c not in cols]
    table = {key: list(rows)} | {c: [rows[name].get(c, float("nan")) for name in rows] for c in cols}
    return write_csv(path, table)


def write_tum(path: str | os.PathLike[str], estimate: Estimate) -> Path:
    """Write the localized frames of ``estimate`` as a TUM trajectory (``t x y z qx qy qz qw``), atomically.

    z = 0 and the quaternion is the yaw rotation about z (file order x, y, z, w). Frames that are not localized (or
    have a non-finite pose) are left out.

    Parameters
    ----------
    path : path-like
        Output file; written under a temporary name in the same folder, then renamed.
    estimate : Estimate
        The trajectory, map frame.

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    xyyaw = np.asarray(estimate.xyyaw, dtype=np.float64)
    t = np.asarray(estimate.times_s, dtype=np.float64)
    if xyyaw.shape != (t.shape[0], 3):
        raise DataError(f"estimate: field 'xyyaw' must have shape ({t.shape[0]}, 3), got {xyyaw.shape}")
    ok = np.asarray(estimate.localized, dtype=bool) & np.isfinite(xyyaw).all(axis=1) & np.isfinite(t)
    yaw = xyyaw[ok, 2]
    zeros = np.zeros(int(ok.sum()))
    rows = np.column_stack([t[ok], xyyaw[ok, 0], xyyaw[ok, 1], zeros, zeros, zeros, np.sin(yaw / 2), np.cos(yaw / 2)])
    with atomic_file(path) as tmp, tmp.open("w") as fh:
        fh.write("# timestamp x y z qx qy qz qw\n")
        np.savetxt(fh, rows, fmt="%.9f")
    return path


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
        write_tum(tmp / "trajectory.tum", result.estimate)
        write_csv(tmp / "frames.csv", frames_columns(obs, result))
        write_json(
            tmp / "metrics.json",
            {
                "policy": result.estimate.policy,
                "mode": result.estimate.mode,
                "metrics": result.metrics,
                "solver": solver_info(result.estimate),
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
        solver = {p: {"solver": solver_info(r.estimate)} for p, r in comparison.results.items()}
        write_json(tmp / "metrics.json", {p: t | solver[p] for p, t in table.items()})
        write_table_csv(tmp / "comparison.csv", table)
        (tmp / "comparison.md").write_text(comparison.markdown() + "\n")
        traj = tmp / "trajectories"
        traj.mkdir()
        for p, r in comparison.results.items():
            write_tum(traj / f"{_safe(p)}.tum", r.estimate)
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
