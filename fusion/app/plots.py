"""Figures: error along the path, trajectories, error CDFs, the monitor's PR curve and reliability diagram, the
stress-matrix heat map.

Every function draws on a fresh figure and writes a PNG (atomically); none needs a display (matplotlib falls back
to Agg without one, and the Makefile sets ``MPLBACKEND=Agg``). Importing this module does not change the backend,
so notebooks keep inline plotting.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np

from vprfuse.fileio import atomic_file

if TYPE_CHECKING:
    from vprfuse.fusion.evaluation.stress import StressCell

#: Most curves (or panels) one figure draws; the rest are chosen by role (:func:`choose_by_role`).
MAX_PANEL_CURVES = 6


def _save(fig: plt.Figure, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    try:
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")
    finally:
        plt.close(fig)
    return path


def plot_error_along_path(
    path: str | os.PathLike[str],
    along_m: np.ndarray,
    errors_m: Mapping[str, np.ndarray],
    tolerance_m: float | None = None,
    title: str = "Along-track error along the route",
) -> Path:
    """Per-frame along-track error (m, log scale) against distance travelled along the query (m), one line per policy.

    Frames that are not localized are NaN in ``errors_m[name]`` and leave gaps.
    """
    fig, ax = plt.subplots(figsize=(10, 4.5))
    colors = _colors(len(errors_m))
    for (name, err), c in zip(errors_m.items(), colors, strict=True):
        ax.plot(along_m, np.maximum(np.asarray(err, float), 1e-3), lw=0.9, label=name, color=c)
    if tolerance_m:
        ax.axhline(tolerance_m, color="k", ls="--", lw=0.8, label=f"tolerance {tolerance_m:g} m")
    ax.set_yscale("log")
    ax.set_xlabel("distance along the query traverse (m)")
    ax.set_ylabel("along-track error (m)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    return _save(fig, path)


def plot_trajectories(
    path: str | os.PathLike[str],
    ref_xy: np.ndarray,
    estimates_xy: Mapping[str, np.ndarray],
    gt_xy: np.ndarray | None = None,
    title: str = "Estimated trajectories over the reference route",
) -> Path:
    """Reference route (grey), query ground truth (black dashed) and each policy's estimate (x, y in m)."""
    names = list(estimates_xy)
    ncol = 2 if len(names) == 4 else min(3, max(1, len(names)))
    nrow = int(np.ceil(len(names) / ncol)) or 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.8 * nrow), squeeze=False, layout="constrained")
    for ax, name in zip(axes.flat, names, strict=False):
        ax.plot(ref_xy[:, 0], ref_xy[:, 1], color="0.75", lw=4, label="reference")
        if gt_xy is not None:
            ax.plot(gt_xy[:, 0], gt_xy[:, 1], "k--", lw=0.8, label="ground truth")
        xy = np.asarray(estimates_xy[name])
        ax.plot(xy[:, 0], xy[:, 1], lw=1, color="C3", label="estimate")
        ax.set_title(name, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def plot_error_trajectories(
    path: str | os.PathLike[str],
    ref_xy: np.ndarray,
    gt_xy: np.ndarray,
    estimates_xy: Mapping[str, np.ndarray],
    errors_m: Mapping[str, np.ndarray],
    tolerance_m: float | None = None,
    title: str = "Estimates coloured by position error",
) -> Path:
    """Each policy's estimated positions (x, y in m) coloured by their position error (m, log colour scale shared by
    every panel), over the reference route (grey) and the query ground truth (black dashed); frames without an
    estimate are not drawn (the panel title gives the share localized).

    Parameters
    ----------
    ref_xy, gt_xy : ndarray, shape (n_ref, 2) and (N, 2)
    estimates_xy : mapping of str to ndarray, shape (N, 2)
        NaN where not localized.
    errors_m : mapping of str to ndarray, shape (N,)
        Position error per frame, m (NaN where not localized).
    """
    from matplotlib.colors import LogNorm

    names = list(estimates_xy)[:MAX_PANEL_CURVES]
    finite = np.concatenate([np.asarray(errors_m[n], float) for n in names] + [np.empty(0)])
    finite = finite[np.isfinite(finite)]
    lo = max(float(finite.min()) if finite.size else 1e-2, 1e-3)
    hi = max(float(finite.max()) if finite.size else 1.0, lo * 10)
    norm = LogNorm(vmin=lo, vmax=hi)
    ncol = min(3, max(1, len(names)))
    nrow = int(np.ceil(len(names) / ncol)) or 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.8 * nrow), squeeze=False, layout="constrained")
    image = None
    for ax, name in zip(axes.flat, names, strict=False):
        ax.plot(ref_xy[:, 0], ref_xy[:, 1], color="0.8", lw=4, label="reference route")
        ax.plot(gt_xy[:, 0], gt_xy[:, 1], "k--", lw=0.7, label="ground truth")
        xy = np.asarray(estimates_xy[name], float)
        err = np.asarray(errors_m[name], float)
        ok = np.isfinite(xy).all(axis=1) & np.isfinite(err)
        image = ax.scatter(xy[ok, 0], xy[ok, 1], c=np.maximum(err[ok], lo), s=5, cmap="plasma", norm=norm)
        ax.set_title(f"{name} ({ok.mean() if len(ok) else 0:.0%} of frames localized)", fontsize=9)
        if not ok.any():
            ax.text(0.5, 0.5, "no estimate: nothing localized", ha="center", va="center", transform=ax.transAxes)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    if image is not None:
        bar = fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.85)
        bar.set_label("position error (m)" + (f"; tolerance {tolerance_m:g} m" if tolerance_m else ""))
        if tolerance_m and lo < tolerance_m < hi:
            bar.ax.axhline(tolerance_m, color="w", lw=1.5)
    axes.flat[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.12), ncol=2, frameon=False)
    fig.suptitle(title)
    return _save(fig, path)


def plot_error_cdf(
    path: str | os.PathLike[str],
    errors_m: Mapping[str, np.ndarray],
    tolerance_m: float | None = None,
    title: str = "Cumulative distribution of along-track error",
) -> Path:
    """Empirical CDF of the along-track error (m, log x) over localized frames, one curve per policy."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for (name, err), c in zip(errors_m.items(), _colors(len(errors_m)), strict=True):
        e = np.sort(np.asarray(err, float)[np.isfinite(err)])
        if len(e) == 0:
            continue
        ax.step(np.maximum(e, 1e-3), np.arange(1, len(e) + 1) / len(e), where="post", label=name, color=c)
    if tolerance_m:
        ax.axvline(tolerance_m, color="k", ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("along-track error (m)")
    ax.set_ylabel("fraction of localized frames")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # no curve where no policy localized a frame
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no localized frames", ha="center", va="center", transform=ax.transAxes)
    return _save(fig, path)


def plot_precision_recall(
    path: str | os.PathLike[str],
    probability: np.ndarray,
    labels: np.ndarray,
    operating_points: Mapping[str, np.ndarray] | None = None,
    accepted: np.ndarray | None = None,
    title: str = "Integrity monitor: precision–recall of accepted matches",
) -> Path:
    """The primary monitor's PR curve over its threshold, its operating point, and other gates as points.

    ``accepted`` is the monitor's own verdicts (its operating point); default ``probability >= 0.5``.
    """
    from vprfuse.integrity.precision_recall import precision_recall_curve  # lazy: keeps this module light

    y = np.asarray(labels).astype(bool)
    curve = precision_recall_curve(probability, y)
    prec, rec = curve.precision, curve.recall
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(rec, prec, color="C0", label="monitor (threshold sweep)")
    acc = np.asarray(probability) >= 0.5 if accepted is None else np.asarray(accepted, bool)
    ax.plot(*_point(acc, y), "o", color="C0", ms=8, label="monitor (its threshold)")
    ax.axhline(y.mean() if len(y) else 0, color="0.5", ls=":", label="accept all (VPR)")
    for i, (name, gate) in enumerate((operating_points or {}).items()):
        ax.plot(*_point(np.asarray(gate, bool), y), "s", color=f"C{i + 1}", ms=7, label=name)
    ax.set_xlabel("recall (accepted in-tolerance / all in-tolerance)")
    ax.set_ylabel("precision (in-tolerance / accepted)")
    ax.set_xlim(0, 1.02)
    low = np.nanmin(prec, initial=1.0) if prec.size else 1.0
    ax.set_ylim(max(0.0, min(low, y.mean() if len(y) else 1.0) - 0.05), 1.01)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    return _save(fig, path)


def plot_heatmap(
    path: str | os.PathLike[str],
    panels: Mapping[str, np.ndarray],
    row_labels: list[str],
    col_labels: list[str],
    label: str = "mean along-track error (m)",
    title: str = "Mean along-track error, policy x pair",
) -> Path:
    """One heat map per panel (e.g. per mode) of ``values[row, col]`` on a shared log colour scale.

    NaN cells (a failed pair) are grey with a cross; values are written in the cells while they fit.
    """
    from matplotlib.colors import LogNorm

    arrays = {k: np.asarray(v, float) for k, v in panels.items()}
    finite = np.concatenate([a[np.isfinite(a) & (a > 0)] for a in arrays.values()] + [np.empty(0)])
    lo, hi = (finite.min(), finite.max()) if finite.size else (1e-2, 1.0)
    norm = LogNorm(vmin=lo, vmax=max(hi, lo * 1.01))
    n_r, n_c = len(row_labels), len(col_labels)
    w = min(max(5.0, 0.55 * n_c + 2.5), 40.0)
    h = min(max(2.0, 0.32 * n_r + 1.4), 12.0)
    fig, axes = plt.subplots(len(arrays), 1, figsize=(w, h * len(arrays)), squeeze=False, layout="constrained")
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
    im: Any = None  # the last axes' image, for the shared colour bar
    for ax, (name, a) in zip(axes[:, 0], arrays.items(), strict=True):
        im = ax.imshow(np.where(a > 0, a, np.nan), cmap=cmap, norm=norm, aspect="auto", interpolation="nearest")
        ax.set_yticks(range(n_r), row_labels, fontsize=7)
        ax.set_xticks(range(n_c), col_labels if n_c <= 80 else [""] * n_c, fontsize=7, rotation=60, ha="right")
        ax.set_title(name, fontsize=9)
        for r, c in zip(*np.nonzero(~np.isfinite(a)), strict=True):
            ax.plot(c, r, "x", color="0.4", ms=5)
        if n_r * n_c <= 400:
            for (r, c), v in np.ndenumerate(a):
                if np.isfinite(v):
                    dark = norm(max(v, lo)) < 0.6
                    ax.text(c, r, f"{v:.2g}", ha="center", va="center", fontsize=6, color="w" if dark else "k")
    fig.colorbar(im, ax=axes[:, 0].tolist(), label=label, shrink=0.9)
    fig.suptitle(title)
    return _save(fig, path)


def plot_reliability(
    path: str | os.PathLike[str],
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    n_bins: int = 10,
    title: str = "Integrity monitor: reliability of P(in tolerance)",
    min_count: int = 20,
) -> Path:
    """Reliability diagram: observed in-tolerance share per bin of predicted probability, one line per entry.

    ``curves`` maps a label to ``(probability, labels)``; each label shows its expected calibration error (over
    every bin). Bins with fewer than ``min_count`` matches are not drawn (their share is mostly noise).
    """
    from vprfuse.integrity.calibration import expected_calibration_error, reliability_curve

    fig, ax = plt.subplots(figsize=(5.0, 5.0))
    ax.plot([0, 1], [0, 1], color="0.5", ls=":", label="perfectly calibrated")
    for color, (name, (p, y)) in zip(_colors(len(curves)), curves.items(), strict=True):
        conf, freq, count = reliability_curve(p, y, n_bins)
        full = count >= min_count
        ece = expected_calibration_error(p, y, n_bins)
        ax.plot(conf[full], freq[full], "o-", color=color, ms=4, label=f"{name} (ECE {ece:.3f})")
    ax.set_xlabel("predicted P(in tolerance)")
    ax.set_ylabel("observed in-tolerance share")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def _colors(n: int) -> list:
    """Distinct colours for n lines (tab10 up to 10, tab20 beyond, where tab10 would repeat)."""
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _point(accepted: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(recall, precision) of accepting ``accepted`` against labels ``y``; NaN (not drawn) where undefined."""
    from vprfuse.integrity.precision_recall import acceptance_metrics

    m = acceptance_metrics(accepted, y)
    return m["recall"], m["precision"]


def plot_stress_matrix(
    path: str | os.PathLike[str],
    cells: Sequence[StressCell],
    title: str = "Where the integrity monitor pays: best monitor-free vs best monitor-aware policy",
) -> Path:
    """Heat map of :func:`vprfuse.fusion.evaluation.stress.stress_matrix` cells, one panel per mode.

    Rows are the worlds (by falling inlier share), columns fix rate x odometry quality. The colour is
    log10(best monitor-free error / best monitor-aware error) of the mean along-track error: red where the monitor
    pays, blue where a monitor-free policy is better, white where they tie. Each cell is annotated with the two
    errors (m), the winning policies and the oracle's error (with the share of frames localized where it is below
    99 %); hatched cells are those where both winners miss the oracle by more than the tolerance.
    """
    from matplotlib.patches import Rectangle

    modes = list(dict.fromkeys(c.mode for c in cells))
    rows = sorted(dict.fromkeys(c.row for c in cells), key=lambda r: -next(c.inlier_share for c in cells if c.row == r))
    cols = list(dict.fromkeys(c.column for c in cells))
    share = {c.row: c.inlier_share for c in cells}
    fig, axes = plt.subplots(
        len(modes), 1, figsize=(2.0 * len(cols) + 2.5, 1.0 * len(rows) * len(modes) + 1.6), squeeze=False
    )
    limit = 2.0  # colour saturates at a factor of 100
    image: Any = None  # the last axes' image, for the shared colour bar
    for ax, mode in zip(axes[:, 0], modes, strict=True):
        grid = np.full((len(rows), len(cols)), np.nan)
        for c in cells:
            if c.mode != mode:
                continue
            i, j = rows.index(c.row), cols.index(c.column)
            ratio = float(np.clip(np.log10(max(c.free_m, 1e-3) / max(c.aware_m, 1e-3)), -limit, limit))
            grid[i, j] = ratio
            lines = []
            for p, err in ((c.best_free, c.free_m), (c.best_aware, c.aware_m), ("oracle", c.oracle_m)):
                loc = c.error_m(p, "localized_fraction") if p in c.metrics else 1.0
                lines.append(f"{p} {err:.2f}" + (f" ({loc:.0%} loc.)" if loc < 0.99 else ""))
            text = "\n".join(lines)
            ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color="w" if abs(ratio) > 1.2 else "k")
            if c.misses(c.best_free) and c.misses(c.best_aware):
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="///", edgecolor="0.45", lw=0))
        image = ax.imshow(grid, cmap="RdBu_r", vmin=-limit, vmax=limit, aspect="auto")
        ax.set_xticks(range(len(cols)), cols, fontsize=7)
        ax.set_yticks(range(len(rows)), [f"{r}\n({share[r]:.0%} in tol.)" for r in rows], fontsize=7)
        note = "hatched: both miss the oracle by more than the tolerance"
        ax.set_title(f"{mode} mode (mean along-track error, m; {note})", fontsize=9)
    bar = fig.colorbar(image, ax=axes[:, 0].tolist(), shrink=0.8)
    bar.set_label("log10(monitor-free / monitor-aware error)", fontsize=8)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)
