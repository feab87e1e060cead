"""What every figure shares: each policy's role (oracle, monitor-aware, baseline) and colour by role, the choice of
at most :data:`MAX_PANEL_CURVES` policies per panel, labels that say a policy's coverage, and writing a figure as a
PNG atomically. The figures themselves are in :mod:`vprfuse.app.plots`."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from vprfuse.fileio import atomic_file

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


def chosen_note(chosen: Sequence[str], names: Sequence[str]) -> str:
    """A title suffix where a panel draws fewer than all policies."""
    if len(chosen) == len(names):
        return ""
    return f"\n{len(chosen)} of {len(names)} policies, chosen by role (every one is in frames.csv)"


def save_figure(fig: plt.Figure, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` to ``path`` as a PNG, whole or not at all, and close it; ``path``."""
    path = Path(path)
    try:
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")
    finally:
        plt.close(fig)
    return path
