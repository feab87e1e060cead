"""Figures: error along the path, trajectories, error CDFs, the monitor's PR curve and reliability diagram; the
grid heat maps (:mod:`vprfuse.app.plot_grids`) and the roles and colours every figure shares
(:mod:`vprfuse.app.plot_roles`) are named here too.

Every function draws on a fresh figure and writes a PNG (atomically); none needs a display (matplotlib falls back
to Agg without one, and the Makefile sets ``MPLBACKEND=Agg``). Importing this module does not change the backend,
so notebooks keep inline plotting.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from vprfuse.app.plot_grids import plot_heatmap, plot_stress_matrix
from vprfuse.app.plot_roles import (
    ERROR_FLOOR_M,
    FULL_COVERAGE,
    LEADERS,
    MAX_PANEL_CURVES,
    ROLE_COLOURS,
    choose_by_role,
    chosen_note,
    policy_role,
    role_colours,
    save_figure,
    with_coverage,
)

__all__ = [
    "ERROR_FLOOR_M",
    "FULL_COVERAGE",
    "LEADERS",
    "MAX_PANEL_CURVES",
    "ROLE_COLOURS",
    "choose_by_role",
    "plot_error_along_path",
    "plot_error_cdf",
    "plot_error_trajectories",
    "plot_heatmap",
    "plot_precision_recall",
    "plot_reliability",
    "plot_stress_matrix",
    "plot_trajectories",
    "policy_role",
    "role_colours",
    "with_coverage",
]


def plot_error_along_path(
    path: str | os.PathLike[str],
    along_m: np.ndarray,
    errors_m: Mapping[str, np.ndarray],
    tolerance_m: float | None = None,
    title: str = "Along-track error along the route",
    accepted: np.ndarray | None = None,
    in_tolerance: np.ndarray | None = None,
    scores: Mapping[str, float] | None = None,
) -> Path:
    """Per-frame along-track error (m, log scale) against distance travelled along the query (m), one line per policy
    (at most :data:`MAX_PANEL_CURVES`, :func:`choose_by_role`), with the monitor's verdicts beneath.

    Frames that are not localized are NaN in ``errors_m[name]`` and leave gaps; a policy that localizes fewer than
    all frames says its share in the legend. ``accepted`` (the monitor's verdict per frame, shape (N,)) adds a strip
    beneath: with ``in_tolerance`` (the ground-truth labels) accepted/rejected and correct/wrong, else accepted or
    rejected. ``scores`` (lower is better; default each curve's mean error) rank the policies within a role.
    """
    names = list(errors_m)
    errs = {n: np.asarray(errors_m[n], float) for n in names}
    means = {n: float(np.nanmean(e)) if np.isfinite(e).any() else np.nan for n, e in errs.items()}
    chosen = choose_by_role(names, means if scores is None else scores)
    colours = role_colours(chosen)
    if accepted is None:
        fig, ax = plt.subplots(figsize=(11, 4.5), layout="constrained")
        strip = None
    else:
        fig, (ax, strip) = plt.subplots(
            2, 1, figsize=(11, 5.8), sharex=True, gridspec_kw={"height_ratios": [4, 1.2]}, layout="constrained"
        )
    for n in chosen:
        e = errs[n]
        label = with_coverage(n, float(np.isfinite(e).mean()) if len(e) else np.nan)
        ls = "--" if policy_role(n) == "oracle" else "-"
        ax.plot(along_m, np.maximum(e, ERROR_FLOOR_M), lw=0.9, ls=ls, label=label, color=colours[n])
    if tolerance_m:
        ax.axhline(tolerance_m, color="0.3", ls=":", lw=1.0, label=f"tolerance {tolerance_m:g} m")
    ax.set_yscale("log")
    ax.set_ylabel(f"along-track error (m)\n(below {ERROR_FLOOR_M * 1000:g} mm drawn at {ERROR_FLOOR_M * 1000:g} mm)")
    ax.set_title(title + chosen_note(chosen, names), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="outside right upper", frameon=False)
    if strip is not None:
        acc = np.asarray(accepted, bool)
        if in_tolerance is not None:
            ok = np.asarray(in_tolerance, bool)
            rows = {
                "accepted, correct": (acc & ok, "#2ca02c"),
                "accepted, wrong": (acc & ~ok, "#d62728"),
                "rejected, correct": (~acc & ok, "#ff7f0e"),
                "rejected, wrong": (~acc & ~ok, "0.6"),
            }
        else:
            rows = {"accepted": (acc, "#1f77b4"), "rejected": (~acc, "0.6")}
        for k, (mask, colour) in enumerate(rows.values()):
            strip.vlines(np.asarray(along_m)[mask], k, k + 0.8, color=colour, lw=0.6)
        strip.set_yticks(np.arange(len(rows)) + 0.4, [f"{r} ({_share(m.mean())})" for r, (m, _) in rows.items()])
        strip.tick_params(axis="y", labelsize=7)
        strip.set_ylim(len(rows), 0)
        strip.set_title("the monitor's verdict on each frame's VPR match", fontsize=8)
        strip.set_xlabel("distance along the query traverse (m)")
    else:
        ax.set_xlabel("distance along the query traverse (m)")
    return save_figure(fig, path)


def plot_trajectories(
    path: str | os.PathLike[str],
    ref_xy: np.ndarray,
    estimates_xy: Mapping[str, np.ndarray],
    gt_xy: np.ndarray | None = None,
    title: str = "Estimated trajectories over the reference route",
    scores: Mapping[str, float] | None = None,
) -> Path:
    """Reference route (grey), query ground truth (black dashed) and each policy's estimate (x, y in m), one panel each
    (at most :data:`MAX_PANEL_CURVES`, :func:`choose_by_role`); a panel title gives the share of frames localized
    where it is below all, and a policy with no estimate says so in its panel. ``scores`` as
    :func:`plot_error_along_path`'s (default: the given order)."""
    every = list(estimates_xy)
    names = choose_by_role(every, scores)
    ncol = 2 if len(names) == 4 else min(3, max(1, len(names)))
    nrow = int(np.ceil(len(names) / ncol)) or 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.8 * nrow), squeeze=False, layout="constrained")
    for ax, name in zip(axes.flat, names, strict=False):
        ax.plot(ref_xy[:, 0], ref_xy[:, 1], color="0.75", lw=4, label="reference")
        if gt_xy is not None:
            ax.plot(gt_xy[:, 0], gt_xy[:, 1], "k--", lw=0.8, label="ground truth")
        xy = np.asarray(estimates_xy[name], float)
        ok = np.isfinite(xy).all(axis=1)
        ax.plot(xy[:, 0], xy[:, 1], lw=1, color="C3", label="estimate")
        ax.set_title(with_coverage(name, float(ok.mean()) if len(ok) else np.nan), fontsize=9)
        if not ok.any():
            ax.text(0.5, 0.5, "no estimate: it localized no frame", ha="center", va="center", transform=ax.transAxes)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    fig.legend(*axes.flat[0].get_legend_handles_labels(), fontsize=7, loc="outside lower center", ncol=3, frameon=False)
    fig.suptitle(title + chosen_note(names, every))
    return save_figure(fig, path)


def plot_error_trajectories(
    path: str | os.PathLike[str],
    ref_xy: np.ndarray,
    gt_xy: np.ndarray,
    estimates_xy: Mapping[str, np.ndarray],
    errors_m: Mapping[str, np.ndarray],
    tolerance_m: float | None = None,
    title: str = "Estimates coloured by position error",
    scores: Mapping[str, float] | None = None,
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

    names = choose_by_role(list(estimates_xy), scores)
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
    fig.legend(*axes.flat[0].get_legend_handles_labels(), fontsize=7, loc="outside lower center", ncol=2, frameon=False)
    fig.suptitle(title + chosen_note(names, list(estimates_xy)))
    return save_figure(fig, path)


def plot_error_cdf(
    path: str | os.PathLike[str],
    errors_m: Mapping[str, np.ndarray],
    tolerance_m: float | None = None,
    title: str = "Cumulative distribution of along-track error",
    evaluated: Mapping[str, np.ndarray | None] | None = None,
    scores: Mapping[str, float] | None = None,
) -> Path:
    """Share of *all evaluated frames* whose along-track error (m, log x) is at most a value, one curve per policy (at
    most :data:`MAX_PANEL_CURVES`, :func:`choose_by_role`).

    A frame a policy did not localize counts as beyond the axis, so its curve ends at the share it localized and a
    policy that localizes 15 % of frames cannot look as good as one at 100 %. ``evaluated`` gives each policy's
    scoring window (boolean, shape (N,); default every frame); ``scores`` as :func:`plot_error_along_path`'s.
    """
    names = list(errors_m)
    windows = {n: (evaluated or {}).get(n) for n in names}
    errs = {}
    for n in names:
        e = np.asarray(errors_m[n], float)
        w = windows[n]
        errs[n] = e if w is None else e[np.asarray(w, bool)]
    means = {n: float(np.nanmean(e)) if np.isfinite(e).any() else np.nan for n, e in errs.items()}
    chosen = choose_by_role(names, means if scores is None else scores)
    colours = role_colours(chosen)
    fig, ax = plt.subplots(figsize=(8.5, 4.5), layout="constrained")
    empty = []
    for n in chosen:
        e = errs[n]
        done = np.sort(e[np.isfinite(e)])
        if len(e) == 0 or len(done) == 0:
            empty.append(n)
            continue
        share = np.arange(1, len(done) + 1) / len(e)
        ls = "--" if policy_role(n) == "oracle" else "-"
        label = with_coverage(n, len(done) / len(e), "evaluated frames")
        ax.step(np.maximum(done, ERROR_FLOOR_M), share, where="post", label=label, color=colours[n], ls=ls)
    if tolerance_m:
        ax.axvline(tolerance_m, color="0.3", ls=":", lw=1.0, label=f"tolerance {tolerance_m:g} m")
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(f"along-track error (m; below {ERROR_FLOOR_M * 1000:g} mm drawn at {ERROR_FLOOR_M * 1000:g} mm)")
    ax.set_ylabel("share of evaluated frames")
    note = "unlocalized frames count as beyond the axis: a curve ends at the share localized"
    ax.set_title(f"{title}{chosen_note(chosen, names)}\n{note}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    if empty:
        ax.text(
            0.02, 0.95, "no estimate (not drawn): " + ", ".join(empty), transform=ax.transAxes, fontsize=7, va="top"
        )
    if any(n not in empty for n in chosen):
        fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="outside right upper", frameon=False)
    else:
        ax.text(0.5, 0.5, "no localized frames", ha="center", va="center", transform=ax.transAxes)
    return save_figure(fig, path)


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
    fig, ax = plt.subplots(figsize=(7.5, 4.5), layout="constrained")
    ax.plot(rec, prec, color="C0", label="monitor (threshold sweep)")
    acc = np.asarray(probability) >= 0.5 if accepted is None else np.asarray(accepted, bool)
    op_rec, op_prec = _point(acc, y)
    ax.plot(op_rec, op_prec, "o", color="C0", ms=8, label="monitor (its threshold)")
    if np.isfinite(op_rec) and np.isfinite(op_prec):
        # where a held-out precision target sets the threshold, the in-tolerance matches it rejects are its price
        ax.annotate(
            f"operating point: precision {op_prec:.2f}, recall {op_rec:.2f}\n"
            f"accepts {_share(acc.mean())} of matches; the threshold is set for\n"
            "precision on held-out data, recall is what that costs",
            (op_rec, op_prec),
            xytext=(0.03, 0.12),
            textcoords="axes fraction",
            fontsize=7,
            arrowprops={"arrowstyle": "->", "color": "0.4", "lw": 0.8},
        )
    ax.axhline(y.mean() if len(y) else 0, color="0.5", ls=":", label="accept all (VPR)")
    lows = []
    for i, (name, gate) in enumerate((operating_points or {}).items()):
        g_rec, g_prec = _point(np.asarray(gate, bool), y)
        label = name if np.isfinite(g_prec) else f"{name} (accepts no match: not drawn)"
        ax.plot(g_rec, g_prec, "s", color=f"C{i + 1}", ms=7, label=label)
        lows.append(g_prec)
    ax.set_xlabel("recall (accepted in-tolerance / all in-tolerance)")
    ax.set_ylabel("precision (in-tolerance / accepted)")
    ax.set_xlim(0, 1.02)
    low = np.nanmin(np.r_[prec, lows], initial=1.0)
    ax.set_ylim(max(0.0, min(low, y.mean() if len(y) else 1.0) - 0.05), 1.01)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="outside right upper", frameon=False)
    return save_figure(fig, path)


def plot_reliability(
    path: str | os.PathLike[str],
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    n_bins: int = 10,
    title: str = "Integrity monitor: reliability of P(in tolerance)",
    min_count: int = 20,
) -> Path:
    """Reliability diagram: observed in-tolerance share per bin of predicted probability, one line per entry.

    ``curves`` maps a label to ``(probability, labels)``; each label shows its expected calibration error (over
    every bin). Each drawn bin is labelled with its number of matches; bins with fewer than ``min_count`` are drawn
    hollow (their share is mostly noise) and left out of the line.
    """
    from vprfuse.integrity.calibration import expected_calibration_error, reliability_curve

    fig, ax = plt.subplots(figsize=(7.5, 5.0), layout="constrained")
    ax.plot([0, 1], [0, 1], color="0.5", ls=":", label="perfectly calibrated")
    for color, (name, (p, y)) in zip(_colors(len(curves)), curves.items(), strict=True):
        conf, freq, count = reliability_curve(p, y, n_bins)
        full = count >= min_count
        sparse = (count > 0) & ~full
        ece = expected_calibration_error(p, y, n_bins)
        ax.plot(conf[full], freq[full], "o-", color=color, ms=4, label=f"{name} (ECE {ece:.3f})")
        ax.plot(conf[sparse], freq[sparse], "o", mfc="none", color=color, ms=4)
        for c, f, k in zip(conf[count > 0], freq[count > 0], count[count > 0], strict=True):
            ax.annotate(f"{int(k)}", (c, f), xytext=(3, -9), textcoords="offset points", fontsize=6, color=color)
    ax.plot([], [], "o", mfc="none", color="0.4", ms=4, label=f"hollow: fewer than {min_count} matches in the bin")
    ax.set_xlabel("predicted P(in tolerance)")
    ax.set_ylabel("observed in-tolerance share")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{title}\n(numbers: matches in each of the {n_bins} bins)", fontsize=10)
    ax.grid(True, alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="outside right upper", frameon=False)
    return save_figure(fig, path)


def _share(x: float) -> str:
    """A share as a percentage, with a decimal where it would read 0 %."""
    return f"{x:.1%}" if 0 < x < 0.01 else f"{x:.0%}"


def _colors(n: int) -> list:
    """Distinct colours for n lines (tab10 up to 10, tab20 beyond, where tab10 would repeat)."""
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _point(accepted: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(recall, precision) of accepting ``accepted`` against labels ``y``; NaN (not drawn) where undefined."""
    from vprfuse.integrity.precision_recall import acceptance_metrics

    m = acceptance_metrics(accepted, y)
    return m["recall"], m["precision"]
