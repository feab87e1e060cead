"""Where the integrity monitor pays: the stress matrix on synthetic worlds with a trained monitor.

``python -m benchmarks.stress_matrix [--out stress_out] [--rows a,b,...] [--monitor mlp.npz | --layout 48] [--replot]``

Rows are synthetic test worlds whose inlier share (VPR matches in tolerance, HOG) differs: the easy campus and
office worlds and the hard ``corridor`` world (a loop with copied 20 m stretches, the route starting in one). The
monitor is real: an MLP (layout 192 unless ``--layout``, alpha 10, 40 epochs, as ``vprfuse demo`` trains it) on the
training worlds ``office-train``, ``campus-train`` and ``corridor-train`` under both conditions, or the monitor file
given with ``--monitor`` (e.g. ``demo_out/monitors/mlp.npz``). Columns: VPR fix rate (10, 1, 0.2 Hz) x odometry
(the world's own, or 5 % scale error and 0.01 rad/m heading bias), in smooth and causal mode. Each cell ranks the
registry's ``"stress"`` policies by mean along-track error (:mod:`vprfuse.fusion.evaluation.stress`).

Writes ``stress_matrix.png`` (the heat map), ``stress_matrix.md`` (the table), ``stress_matrix.csv`` and
``stress_matrix.json`` (every candidate's metrics per cell) under ``--out``, each atomically.

A new row is one entry in :data:`ROWS`: a name and a function ``seed -> (reference, query, tolerance_m)`` giving
traverses with descriptors and ground truth (a long route, real data...).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vprfuse.app import plots
from vprfuse.app.outputs import write_json, write_table_csv
from vprfuse.datasets.synthetic import make_pair
from vprfuse.datasets.traverse import Traverse
from vprfuse.fileio import atomic_file
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.core.policies import get_policy
from vprfuse.fusion.evaluation.compare import run_policy
from vprfuse.fusion.evaluation.stress import ODOMETRY, RATES_HZ, cell_from_dict, stress_matrix, stress_table
from vprfuse.integrity.monitor import Monitor, load_monitor

DESCRIPTOR = "hog"
TRAIN_PRESETS = ("office-train", "campus-train", "corridor-train")
RowSource = Callable[[int], tuple[Traverse, Traverse, float]]


def synthetic_row(preset: str, condition: str, length_m: float | None = None) -> RowSource:
    """A row from a synthetic preset and query condition (HOG descriptors)."""

    def build(seed: int) -> tuple[Traverse, Traverse, float]:
        pair = make_pair(preset, condition, seed=seed, descriptor=DESCRIPTOR, length_m=length_m)
        return pair.reference, pair.query, pair.tolerance_m

    return build


#: Row name -> traverse source. Add a row here and select it with ``--rows``.
ROWS: dict[str, RowSource] = {
    "campus-normal": synthetic_row("campus", "normal"),
    "office-adverse": synthetic_row("office", "adverse"),
    "campus-adverse": synthetic_row("campus", "adverse"),
    "corridor-normal": synthetic_row("corridor", "normal"),
    "corridor-adverse": synthetic_row("corridor", "adverse"),
    # the long route of the demo: 500 m of campus under the adverse condition, the odometry drifting for minutes
    "campus-long": synthetic_row("campus", "adverse", 500.0),
}
DEFAULT_ROWS = ("campus-normal", "campus-adverse", "corridor-normal", "corridor-adverse")


def train_monitor(
    seed: int, epochs: int | None, length_m: float | None, layout: str | None = None, preset: str = "auto"
) -> Monitor:
    """The demo's monitor recipe on the fused training worlds (both conditions of each training preset), through the
    one training entry point: held-out selection over ``layout`` (default every layout) unless ``preset="paper"``."""
    from vprfuse.integrity.training import train_monitor as fit

    pairs = [
        make_pair(p, c, seed=seed, descriptor=DESCRIPTOR, length_m=length_m)
        for p in TRAIN_PRESETS
        for c in ("normal", "adverse")
    ]
    train = [(p.reference, p.query, p.tolerance_m) for p in pairs]
    envs = [p.preset.split("-")[0] for p in pairs]
    kw = {"epochs": epochs} if epochs else {}
    monitor, _ = fit(train, preset=preset, environments=envs, layout=layout, seed=seed, progress=False, **kw)
    return monitor


def add_world_arguments(ap: argparse.ArgumentParser, rows: Sequence[str], seed: int | None = None) -> None:
    """``--monitor`` and ``--rows`` (default ``rows``) for a benchmark that runs on this matrix's worlds, and
    ``--seed`` (the worlds' seed, default ``seed``) unless ``seed`` is None."""
    ap.add_argument("--monitor", help="monitor file (default: train the stress matrix's recipe on seed 0)")
    ap.add_argument("--rows", default=",".join(rows), help="stress matrix rows")
    if seed is not None:
        ap.add_argument("--seed", type=int, default=seed, help="world seed")


def world_arguments(ap: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[list[str], Monitor]:
    """The rows (each checked, an unknown one is ``ap.error``) and the monitor of :func:`add_world_arguments`."""
    rows = [r for r in args.rows.split(",") if r]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        ap.error(f"unknown rows {unknown}; expected some of {', '.join(ROWS)}")
    return rows, load_monitor(args.monitor) if args.monitor else train_monitor(0, None, None)


def world_observations(name: str, seed: int, monitor: Monitor) -> VPRObservations:
    """The observations of row ``name`` at ``seed`` (the worlds' own 10 Hz and odometry) under ``monitor``."""
    ref, qry, tol = ROWS[name](seed)
    return observe(ref, qry, {"monitor": monitor}, tol, progress=False)


def print_table_header(policies: Sequence[str], first: str = "world") -> None:
    """The markdown header of a :func:`policy_rows` table: ``first``, mode, one column per policy."""
    print(f"| {first} | mode | " + " | ".join(policies) + " |\n|" + "---|" * (len(policies) + 2))


def policy_rows(
    label: str,
    obs: VPRObservations,
    policies: Sequence[str],
    cell: Callable[[Any], str],
    run: Callable[[VPRObservations, str, str], Any] = run_policy,
) -> list[str]:
    """One markdown row per mode, causal then smooth: ``cell`` of ``run(obs, policy, mode)`` (default the policy's
    result) for each policy ("–" where the policy has no such mode); each row is printed as it is done."""
    lines = []
    for mode in ("causal", "smooth"):
        cells = [cell(run(obs, p, mode)) if mode in get_policy(p).modes else "–" for p in policies]
        lines.append(f"| {label} | {mode} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="stress_out", help="output folder (files inside are replaced)")
    ap.add_argument("--rows", default=",".join(DEFAULT_ROWS), help=f"comma-separated, from: {', '.join(ROWS)}")
    ap.add_argument("--rates", default=",".join(f"{r:g}" for r in RATES_HZ), help="VPR fix rates, Hz")
    ap.add_argument("--odometry", default=",".join(ODOMETRY), help="odometry qualities")
    ap.add_argument("--modes", default="smooth,causal")
    ap.add_argument("--monitor", help="use this monitor file instead of training one")
    ap.add_argument("--seed", type=int, default=0, help="seeds the worlds, the training and the odometry")
    ap.add_argument("--layout", help="feature layout(s) the trained monitor may use (default: every layout)")
    ap.add_argument("--preset", choices=("auto", "paper"), default="auto", help="monitor training preset")
    ap.add_argument("--quick", action="store_true", help="smoke run: one short row, 1 and 0.2 Hz, a 5-epoch monitor")
    ap.add_argument("--replot", action="store_true", help="redraw the heat map from --out/stress_matrix.json")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.replot:
        data = json.loads((out / "stress_matrix.json").read_text())
        plots.plot_stress_matrix(out / "stress_matrix.png", [cell_from_dict(c) for c in data["cells"]])
        print(f"wrote {out}/stress_matrix.png")
        return 0
    rows = args.rows.split(",")
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        print(f"stress_matrix: error: unknown rows {unknown}; choose from {', '.join(ROWS)}", file=sys.stderr)
        return 2
    rates = tuple(float(r) for r in args.rates.split(","))
    length_m, epochs = None, None
    sources = {r: ROWS[r] for r in rows}
    if args.quick:
        length_m, epochs, rates = 40.0, 5, (1.0, 0.2)
        sources = {"corridor-adverse (40 m)": synthetic_row("corridor", "adverse", length_m)}
    t0 = time.perf_counter()
    if args.monitor:
        monitor = load_monitor(args.monitor)
    else:
        monitor = train_monitor(args.seed, epochs, length_m, args.layout, args.preset)
    t_train = time.perf_counter() - t0
    obs = {}
    for name, source in sources.items():
        ref, qry, tol = source(args.seed)
        obs[name] = observe(ref, qry, {"monitor": monitor}, tol)
    t_obs = time.perf_counter() - t0 - t_train
    cells = stress_matrix(
        obs, rates_hz=rates, odometry=args.odometry.split(","), modes=args.modes.split(","), seed=args.seed
    )
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    plots.plot_stress_matrix(out / "stress_matrix.png", cells)
    summaries = [c.summary() for c in cells]
    write_table_csv(out / "stress_matrix.csv", {f"cell{i}": s for i, s in enumerate(summaries)}, key="cell")
    write_json(
        out / "stress_matrix.json",
        {
            "seed": args.seed,
            "monitor": args.monitor
            or f"trained: MLP {args.layout}, alpha 10, {epochs} epochs on {', '.join(TRAIN_PRESETS)}",
            "rows": {n: {"inlier_share": float(o.verdicts["oracle"].mean()), "frames": len(o)} for n, o in obs.items()},
            "cells": [{**s, "metrics": c.metrics} for s, c in zip(summaries, cells, strict=True)],
        },
    )
    lines = [f"# Stress matrix (seed {args.seed})", ""]
    for name, o in obs.items():
        acc, ok = o.verdicts["monitor"], o.verdicts["oracle"]
        lines.append(
            f"- {name}: {len(o)} frames at 10 Hz, {ok.mean():.1%} of VPR matches in tolerance; the monitor accepts "
            f"{acc.mean():.1%} at precision {ok[acc].mean() if acc.any() else float('nan'):.3f}"
        )
    lines += ["", stress_table(cells), ""]
    with atomic_file(out / "stress_matrix.md") as tmp:
        tmp.write_text("\n".join(lines))
    print("\n".join(lines))
    print(
        f"\n{len(cells)} cells in {wall:.0f} s (monitor {t_train:.0f} s, worlds and matching {t_obs:.0f} s); "
        f"wrote {out}/stress_matrix.png, .md, .csv, .json"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
