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
#: Colours by role: monitor-free baselines warm, policies that read the monitor cool, the oracle black.
ROLE_COLOURS = {
    "baseline": ("#d62728", "#ff7f0e", "#8c564b", "#e377c2", "#bcbd22"),
    "monitor": ("#1f77b4", "#2ca02c", "#9467bd", "#17becf", "#7f7f7f"),
    "oracle": ("#000000",),
    "other": ("#7f7f7f", "#c49c94", "#dbdb8d"),
}
#: The policies a comparison is about: each leads its role wherever a panel has to choose.
LEADERS = ("ungated", "gated")
#: Errors below this (m) are drawn at it on log axes (an estimate exactly on the truth has no logarithm).
ERROR_FLOOR_M = 1e-3
#: A policy that localizes fewer than this share of the frames says so in its label.
FULL_COVERAGE = 0.995


def policy_role(label: str) -> str:
    """``"oracle"`` (gated by ground truth), ``"monitor"`` (reads the learned monitor), ``"baseline"`` (monitor-free
    back ends and the SVM / threshold baselines' gates) or ``"other"`` (not a registered policy).

    ``label`` is a policy name, optionally followed by ``": ..."`` (a figure label such as ``"gated: mean 0.1 m"``).
    """
    from vprfuse.errors import ConfigError
    from vprfuse.fusion.core.policies import get_policy  # lazy: the registry imports the localizers

    try:
        policy = get_policy(label.split(": ", 1)[0].strip())
    except ConfigError:
        return "other"
    if policy.needs_query_ground_truth:
        return "oracle"
    return "monitor" if policy.needs_monitor else "baseline"


def choose_by_role(
    names: Sequence[str], scores: Mapping[str, float] | None = None, limit: int = MAX_PANEL_CURVES
) -> list[str]:
    """At most ``limit`` of ``names`` for one panel, chosen by role (:func:`policy_role`).

    The oracle (one), then the policies that read the monitor and the baselines, about half each (a role with fewer
    leaves its places to the other); :data:`LEADERS` come first in their role, and within a role lower
    ``scores`` (e.g. mean error; NaN last) come first, otherwise the given order. Returned in the order baselines,
    monitor policies, others, oracle.
    """
    names = list(names)
    if len(names) <= limit:
        return names
    scores = scores or {}

    def key(n: str) -> tuple[int, float, int]:
        v = scores.get(n, np.nan)
        return (0 if n in LEADERS else 1, float(v) if np.isfinite(v) else np.inf, names.index(n))

    by_role = {r: sorted((n for n in names if policy_role(n) == r), key=key) for r in ROLE_COLOURS}
    oracle = by_role["oracle"][:1]
    room = limit - len(oracle)
    monitor, baseline, other = by_role["monitor"], by_role["baseline"], by_role["other"]
    n_monitor = min(len(monitor), max((room + 1) // 2, room - len(baseline)))  # fewer baselines: more room here
    n_baseline = min(len(baseline), room - n_monitor)
    n_other = min(len(other), room - n_monitor - n_baseline)
    # the given order within a role, so that the same choice gets the same colours in every figure
    chosen = [
        n
        for group in (baseline[:n_baseline], monitor[:n_monitor], other[:n_other])
        for n in sorted(group, key=names.index)
    ]
    return chosen + oracle


def role_colours(names: Sequence[str]) -> dict[str, str]:
    """A colour per name by its role (:data:`ROLE_COLOURS`), distinct within a role."""
    seen: dict[str, int] = {}
    out = {}
    for n in names:
        role = policy_role(n)
        palette = ROLE_COLOURS[role]
        out[n] = palette[seen.get(role, 0) % len(palette)]
        seen[role] = seen.get(role, 0) + 1
    return out


def with_coverage(name: str, localized_share: float, of: str = "frames") -> str:
    """``name`` with the share of ``of`` (``"frames"``, ``"evaluated frames"``) it localizes, where that is below
    :data:`FULL_COVERAGE`."""
    if not np.isfinite(localized_share) or localized_share >= FULL_COVERAGE:
        return name
    if localized_share == 0:
        return f"{name} (no estimate)"
    return f"{name} (localizes {localized_share:.0%} of {of})"


def _chosen_note(chosen: Sequence[str], names: Sequence[str]) -> str:
    """A title suffix where a panel draws fewer than all policies."""
    if len(chosen) == len(names):
        return ""
    return f"\n{len(chosen)} of {len(names)} policies, chosen by role (every one is in frames.csv)"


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
    ax.set_title(title + _chosen_note(chosen, names), fontsize=10)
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
    return _save(fig, path)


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
    fig.suptitle(title + _chosen_note(names, every))
    return _save(fig, path)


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
    fig.suptitle(title + _chosen_note(names, list(estimates_xy)))
    return _save(fig, path)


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
    ax.set_title(f"{title}{_chosen_note(chosen, names)}\n{note}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    if empty:
        ax.text(
            0.02, 0.95, "no estimate (not drawn): " + ", ".join(empty), transform=ax.transAxes, fontsize=7, va="top"
        )
    if any(n not in empty for n in chosen):
        fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="outside right upper", frameon=False)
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
    return _save(fig, path)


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
