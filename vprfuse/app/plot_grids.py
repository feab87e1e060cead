"""Grid figures: the sweep's heat map of one metric over pairs x policies and the stress matrix's heat map of where
the integrity monitor pays (re-exported by :mod:`vprfuse.app.plots`)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np

from vprfuse.app.plot_roles import save_figure

if TYPE_CHECKING:
    from vprfuse.fusion.evaluation.stress import StressCell

__all__ = ["plot_heatmap", "plot_stress_matrix"]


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
    return save_figure(fig, path)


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
    return save_figure(fig, path)
