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
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vprfuse import fileio
from vprfuse.app import plots
from vprfuse.datasets.traverse import path_length_m
from vprfuse.errors import ConfigError, DataError
from vprfuse.fileio import atomic_file
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.settings import config_to_dict
from vprfuse.fusion.evaluation.compare import EXTRA_COLUMNS, METRIC_COLUMNS, Comparison, PolicyResult, solver_info


def check_new_output(
    path: str | os.PathLike[str],
    force: bool = False,
    what: str = "directory",
    inputs: Iterable[str | os.PathLike[str]] = (),
    file_format: str | None = None,
) -> Path:
    """Raise :class:`~vprfuse.errors.ConfigError` unless an output can be written at ``path``; call before long work.

    Parameters
    ----------
    path : path-like
        The output (``--out``).
    force : bool
        Allow replacing an existing output; only one vprfuse wrote (a folder with :data:`vprfuse.fileio.MARKER`,
        or a ``.npz`` of kind ``file_format``), never the working or home directory, ``/``, or anything holding
        one of ``inputs``.
    what : {"directory", "file"}
        What the output is.
    inputs : iterable of path-like
        The run's input files and folders (reference, query, monitors, config), never replaced.
    file_format : {"traverse", "monitor"}, optional
        For ``what="file"``: the kind of vprfuse file that ``--force`` may replace.
    """
    out = fileio.check_name(path)
    if os.path.lexists(out):
        if not force:
            raise ConfigError(f"{out}: output {what} already exists; choose another --out or pass --force")
        if what == "directory":
            fileio.check_replaceable_dir(out, inputs)
        else:
            _check_replaceable_file(out, inputs, file_format)
    return fileio.check_writable(out)


def vprfuse_file_format(path: str | os.PathLike[str]) -> str | None:
    """``"traverse"`` or ``"monitor"`` for a ``.npz`` file vprfuse wrote (read without unpickling), else None."""
    from vprfuse.datasets.traverse import _FORMAT as TRAVERSE_FORMAT  # the traverse file's own format tag
    from vprfuse.integrity.monitor import FILE_FORMAT as MONITOR_FORMAT

    try:
        z = np.load(path, allow_pickle=False)
    except fileio.NPZ_ERRORS:
        return None
    if not isinstance(z, np.lib.npyio.NpzFile):
        return None
    try:
        with z:
            if "format" in z.files and str(z["format"]) == TRAVERSE_FORMAT:
                return "traverse"
            if "metadata" in z.files and json.loads(str(z["metadata"][()])).get("format") == MONITOR_FORMAT:
                return "monitor"
    except (*fileio.NPZ_ERRORS, KeyError, AttributeError):
        return None
    return None


def _check_replaceable_file(out: Path, inputs: Iterable[str | os.PathLike[str]], file_format: str | None) -> None:
    reason = fileio.protected_reason(out, inputs)
    if reason is None and out.is_symlink():
        reason = "is a symbolic link"
    elif reason is None and not out.is_file():
        reason = "is not a regular file"
    elif reason is None and (found := vprfuse_file_format(out)) != file_format:
        kind = f"a vprfuse {file_format} file" if file_format else "a file vprfuse wrote"
        reason = f"is not {kind}" + (f" (it is a {found} file)" if found else "")
    if reason:
        raise ConfigError(f"{out}: {reason}; --force replaces only a file of the same kind vprfuse wrote")


@contextlib.contextmanager
def atomic_output_dir(
    out_dir: str | os.PathLike[str], force: bool = False, inputs: Iterable[str | os.PathLike[str]] = ()
) -> Iterator[Path]:
    """Yield a temporary sibling of ``out_dir`` to write into; rename it to ``out_dir`` only on success.

    An interrupted or failed run removes the temporary folder, so ``out_dir`` never holds half-written output.
    An existing ``out_dir`` is an error unless ``force`` and :func:`check_new_output` allows replacing it; the new
    output then takes its place in one exchange once complete (see :func:`vprfuse.fileio.atomic_dir`).
    """
    out = check_new_output(out_dir, force, inputs=inputs)
    with fileio.atomic_dir(out, replace=force, marker=True) as tmp:
        yield tmp


def _obs_inputs(obs: VPRObservations) -> list[str]:
    """The reference and query files the observations came from (protected from ``--force``)."""
    paths = [obs.metadata.get(k) for k in ("reference", "query")]
    return [str(p) for p in paths if isinstance(p, (str, os.PathLike)) and os.path.exists(p)]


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
    """Write equal-length columns as a CSV with a header row.

    Floats are written as the shortest decimal that reads back to the same float64 (``repr``), so every float
    column round-trips bitwise; NaN is an empty cell, infinities ``inf``/``-inf``, booleans 0/1.
    """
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
            return "" if math.isnan(float(v)) else repr(float(v))
        if isinstance(v, np.integer):
            return str(int(v))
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
    return write_tum_poses(path, estimate.times_s, estimate.xyyaw, estimate.localized)


def write_tum_poses(
    path: str | os.PathLike[str], times_s: np.ndarray, xyyaw: np.ndarray, keep: np.ndarray | None = None
) -> Path:
    """Write planar poses as a TUM trajectory (see :func:`write_tum`); rows not ``keep`` or not finite are left out.

    Parameters
    ----------
    times_s : ndarray, shape (N,)
        Stamps, s.
    xyyaw : ndarray, shape (N, 3)
        Poses (x m, y m, yaw rad).
    keep : ndarray of bool, shape (N,), optional
        Rows to write (default every finite row).
    """
    path = Path(path)
    xyyaw = np.asarray(xyyaw, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    if xyyaw.shape != (t.shape[0], 3):
        raise DataError(f"estimate: field 'xyyaw' must have shape ({t.shape[0]}, 3), got {xyyaw.shape}")
    ok = np.ones(len(t), bool) if keep is None else np.asarray(keep, dtype=bool)
    ok = ok & np.isfinite(xyyaw).all(axis=1) & np.isfinite(t)
    yaw = xyyaw[ok, 2]
    zeros = np.zeros(int(ok.sum()))
    rows = np.column_stack([t[ok], xyyaw[ok, 0], xyyaw[ok, 1], zeros, zeros, zeros, np.sin(yaw / 2), np.cos(yaw / 2)])
    with atomic_file(path) as tmp, tmp.open("w") as fh:
        fh.write("# timestamp x y z qx qy qz qw\n")
        np.savetxt(fh, rows, fmt="%.9f")
    return path


def write_ground_truth(path: str | os.PathLike[str], obs: VPRObservations) -> Path | None:
    """Write the query's ground truth, the poses every policy is scored against, as ``ground_truth.tum`` (every frame
    with a finite pose); None (nothing written) for a query without ground truth."""
    if obs.gt_xyyaw is None:
        return None
    return write_tum_poses(path, obs.times_s, obs.gt_xyyaw)


#: The columns of ``frames.csv`` (one row per query frame; ``compare`` adds ``policy`` first, one block per policy).
FRAMES_COLUMNS = {
    "time_s": "query frame stamp, float seconds",
    "stamp_ns": "the same stamp, integer nanoseconds (exact)",
    "match_index": "reference frame of the VPR match",
    "match_distance": "descriptor distance of the match",
    "probability": "the monitor's P(match within tolerance); empty without a monitor",
    "accepted": "the monitor's verdict on the match (1 accepted; every match without a monitor)",
    "fix_taken": "1 where this policy took the frame's VPR fix (its gate's verdict, the EKF's own test)",
    "est_x_m": "estimated x, m (empty where not localized)",
    "est_y_m": "estimated y, m",
    "est_yaw_rad": "estimated yaw, rad",
    "localized": "1 where the policy has an estimate",
    "gt_x_m": "ground-truth x, m (empty without ground truth)",
    "gt_y_m": "ground-truth y, m",
    "gt_yaw_rad": "ground-truth yaw, rad",
    "evaluated": "1 where the frame is in the scoring window (metrics.json 'scoring_window')",
    "position_error_m": "planar distance estimate to ground truth, m (APE's per-frame error)",
    "along_track_error_m": "along-track error on the reference route, m",
}


def frames_columns(obs: VPRObservations, result: PolicyResult) -> dict[str, Any]:
    """The per-frame table of ``frames.csv`` (:data:`FRAMES_COLUMNS`): ``time_s`` (float seconds) with ``stamp_ns``
    (integer ns) beside it."""
    from vprfuse.app.result_bag import accepted_fixes
    from vprfuse.datasets.bags import seconds_to_ns

    est = result.estimate
    n = len(obs)
    gt = obs.gt_xyyaw if obs.gt_xyyaw is not None else np.full((n, 3), np.nan)
    prob = obs.probability if obs.probability is not None else np.full(n, np.nan)
    accepted = obs.verdicts.get("monitor", np.ones(n, bool))
    evaluated = result.evaluated if result.evaluated is not None else np.zeros(n, bool)
    localized = np.asarray(est.localized, dtype=bool)
    with np.errstate(invalid="ignore"):
        pos_err = np.where(localized, np.hypot(*(est.xyyaw[:, :2] - gt[:, :2]).T), np.nan)
    columns = {
        "time_s": obs.times_s,
        "stamp_ns": seconds_to_ns(obs.times_s),
        "match_index": obs.match_index,
        "match_distance": obs.match_distance,
        "probability": prob,
        "accepted": accepted,
        "fix_taken": accepted_fixes(obs, est),
        "est_x_m": est.xyyaw[:, 0],
        "est_y_m": est.xyyaw[:, 1],
        "est_yaw_rad": est.xyyaw[:, 2],
        "localized": localized,
        "gt_x_m": gt[:, 0],
        "gt_y_m": gt[:, 1],
        "gt_yaw_rad": gt[:, 2],
        "evaluated": evaluated,
        "position_error_m": pos_err,
        "along_track_error_m": result.along_track_m,
    }
    return columns


def comparison_frames_columns(comparison: Comparison) -> dict[str, Any]:
    """``compare``'s ``frames.csv``: :func:`frames_columns` of every policy stacked (long format), ``policy`` first."""
    blocks = [frames_columns(comparison.obs, r) for r in comparison.results.values()]
    n = len(comparison.obs)
    out: dict[str, Any] = {"policy": np.repeat(np.array(list(comparison.results), dtype=object), n)}
    for key in FRAMES_COLUMNS:
        out[key] = np.concatenate([np.asarray(b[key]) for b in blocks]) if blocks else np.zeros(0)
    return out


def _along_query_m(obs: VPRObservations) -> np.ndarray:
    return path_length_m(obs.gt_xyyaw) if obs.gt_xyyaw is not None else obs.odometer_m


def write_smooth(
    out_dir: str | os.PathLike[str],
    obs: VPRObservations,
    result: PolicyResult,
    force: bool = False,
    localizer: LocalizerConfig | None = None,
) -> Path:
    """Write ``trajectory.tum``, ``ground_truth.tum``, ``frames.csv``, ``metrics.json`` and ``figures/*.png`` for one
    policy.

    ``metrics.json`` holds ``not_scored``: null, or why the run could not be scored (``result.not_scored``);
    ``scoring_window``: the frames the metrics are over (:func:`~vprfuse.fusion.evaluation.compare.scoring_window`);
    ``solver``: the solver's diagnostics (:func:`~vprfuse.fusion.evaluation.compare.solver_info`); and, given the
    settings the run used (``localizer``), ``localizer``: every one of them, a table that ``[localizer]`` takes
    back (:func:`~vprfuse.fusion.core.settings.config_to_dict`; null: unset).
    """
    with atomic_output_dir(out_dir, force=force, inputs=_obs_inputs(obs)) as tmp:
        write_tum(tmp / "trajectory.tum", result.estimate)
        write_ground_truth(tmp / "ground_truth.tum", obs)
        write_csv(tmp / "frames.csv", frames_columns(obs, result))
        write_json(
            tmp / "metrics.json",
            {
                "policy": result.estimate.policy,
                "mode": result.estimate.mode,
                "metrics": result.metrics,
                "scoring_window": result.window,
                "solver": solver_info(result.estimate),
                "not_scored": getattr(result, "not_scored", None),
                "metadata": obs.metadata,
            }
            | ({} if localizer is None else {"localizer": config_to_dict(localizer)}),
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
            _plot_errors(figs, obs, {name: result})
            _plot_error_trajectories(figs / "error_trajectory.png", obs, {name: result})
    return Path(out_dir)


def _plot_errors(figs: Path, obs: VPRObservations, results: Mapping[str, PolicyResult]) -> None:
    """``error_along_path.png`` (with the monitor's verdicts beneath, where there is a monitor) and
    ``error_cdf.png`` (over each policy's evaluated frames)."""
    errs = {p: r.along_track_m for p, r in results.items()}
    plots.plot_error_along_path(
        figs / "error_along_path.png",
        _along_query_m(obs),
        errs,
        obs.tolerance_m,
        accepted=obs.verdicts.get("monitor"),
        in_tolerance=obs.verdicts.get("oracle"),
        scores=_scores(results),
    )
    evaluated = {p: r.evaluated for p, r in results.items()}
    plots.plot_error_cdf(figs / "error_cdf.png", errs, obs.tolerance_m, evaluated=evaluated, scores=_scores(results))


def _scores(results: Mapping[str, PolicyResult]) -> dict[str, float]:
    """What ranks policies within a role where a figure draws only some: the mean along-track error (m)."""
    return {p: float(r.metrics.get("along_track_mean_m", np.nan)) for p, r in results.items()}


def _plot_error_trajectories(path: Path, obs: VPRObservations, results: Mapping[str, PolicyResult]) -> None:
    """The error-coloured trajectory figure: each policy's estimate coloured by its position error (m)."""
    errs = {p: frames_columns(obs, r)["position_error_m"] for p, r in results.items()}
    assert obs.gt_xyyaw is not None  # drawn only where there is ground truth
    plots.plot_error_trajectories(
        path,
        obs.ref_xyyaw[:, :2],
        obs.gt_xyyaw[:, :2],
        {p: estimate_xy(r.estimate) for p, r in results.items()},
        errs,
        obs.tolerance_m,
        scores=_scores(results),
    )


def write_comparison(
    out_dir: str | os.PathLike[str],
    comparison: Comparison,
    force: bool = False,
    extra: Mapping[str, Any] | None = None,
    localizer: LocalizerConfig | None = None,
) -> Path:
    """Write ``metrics.json``, ``comparison.csv``, ``comparison.md``, ``frames.csv`` (every policy, long format:
    :data:`FRAMES_COLUMNS` after ``policy``), ``ground_truth.tum``, per-policy TUM files and the figures.

    Each policy's row of ``metrics.json`` holds ``not_scored``: null, or why that policy could not be scored;
    ``scoring_window``: the frames its metrics are over; and ``solver``: the solver's diagnostics
    (:func:`~vprfuse.fusion.evaluation.compare.solver_info`). ``run.json`` (given ``extra`` or ``localizer``) holds
    ``extra``, the observations' metadata and, given the settings the policies ran with, ``localizer``: every one of
    them (as :func:`write_smooth`'s ``metrics.json``).
    """
    obs = comparison.obs
    with atomic_output_dir(out_dir, force=force, inputs=_obs_inputs(obs)) as tmp:
        columns = METRIC_COLUMNS + EXTRA_COLUMNS
        table = {p: {k: m.get(k) for k in columns} for p, m in comparison.table().items()}
        reasons = {p: getattr(r, "not_scored", None) for p, r in comparison.results.items()}
        solver = {p: solver_info(r.estimate) for p, r in comparison.results.items()}
        windows = {p: r.window for p, r in comparison.results.items()}
        write_json(
            tmp / "metrics.json",
            {
                p: row | {"not_scored": reasons.get(p), "scoring_window": windows.get(p), "solver": solver.get(p)}
                for p, row in table.items()
            },
        )
        write_table_csv(tmp / "comparison.csv", table)
        (tmp / "comparison.md").write_text(comparison.markdown() + "\n")
        write_csv(tmp / "frames.csv", comparison_frames_columns(comparison))
        write_ground_truth(tmp / "ground_truth.tum", obs)
        traj = tmp / "trajectories"
        traj.mkdir()
        for p, r in comparison.results.items():
            write_tum(traj / f"{_safe(p)}.tum", r.estimate)
        if extra or localizer is not None:
            record = dict(extra or {}) | {"metadata": obs.metadata}
            if localizer is not None:
                record["localizer"] = config_to_dict(localizer)
            write_json(tmp / "run.json", record)
        figs = tmp / "figures"
        figs.mkdir()
        plots.plot_trajectories(
            figs / "trajectories.png",
            obs.ref_xyyaw[:, :2],
            {p: estimate_xy(r.estimate) for p, r in comparison.results.items()},
            None if obs.gt_xyyaw is None else obs.gt_xyyaw[:, :2],
            scores=_scores(comparison.results),
        )
        if obs.gt_xyyaw is not None:
            _plot_errors(figs, obs, comparison.results)
            _plot_error_trajectories(figs / "error_trajectory.png", obs, comparison.results)
            if obs.probability is not None and "oracle" in obs.verdicts:
                others = {k: v for k, v in obs.verdicts.items() if k in ("svm", "np", "nr")}
                labels = obs.verdicts["oracle"]
                plots.plot_precision_recall(
                    figs / "monitor_pr.png", obs.probability, labels, others, accepted=obs.verdicts.get("monitor")
                )
                plots.plot_reliability(
                    figs / "monitor_reliability.png", {"monitor on this query": (obs.probability, labels)}
                )
    return Path(out_dir)


def estimate_xy(est: Estimate) -> np.ndarray:
    """Estimated positions (m), shape (N, 2), NaN where not localized (gaps in plots)."""
    xy = est.xyyaw[:, :2].copy()
    xy[~est.localized] = np.nan
    return xy


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
