"""Which frames' monitor probability the topometric filter should read: ``TopoConfig.monitor_frames``.

``python -m benchmarks.topo_monitor [--monitor mlp.npz] [--seeds 0,1,2] [--rows a,b] [--nordland] [--out DIR]``

Runs ``topo`` with the monitor's probability on the accepted matches only (``"accepted"``, the default) and on every
frame (``"all"``), and ``topo:vpr`` (no monitor), on the stress matrix's rows and cells
(:mod:`benchmarks.stress_matrix`: fix rate 10, 1, 0.2 Hz x good / poor odometry, causal and smooth) for each seed,
and with ``--nordland`` on the Nordland test route (monitor trained on places 0-1787). Without
``--monitor`` the stress matrix's monitor recipe is trained first. Prints one markdown table per seed (along-track
mean error, m) and a summary (mean and max over the cells, cells above 1 m); ``--out`` also writes them as
``topo_monitor.md`` and the numbers as ``topo_monitor.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.stress_matrix import DEFAULT_ROWS, add_world_arguments, world_arguments, world_observations
from vprfuse.app.outputs import write_json
from vprfuse.fileio import atomic_file
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.evaluation.compare import run_policy
from vprfuse.fusion.evaluation.stress import ODOMETRY, RATES_HZ, cell_observations

#: (label, policy, monitor_frames) of each column.
VARIANTS = (("accepted", "topo", "accepted"), ("all", "topo", "all"), ("no monitor", "topo:vpr", "accepted"))
MODES = ("causal", "smooth")


def _configs() -> dict[str, LocalizerConfig]:
    base = LocalizerConfig()
    return {
        f: dataclasses.replace(base, topo=dataclasses.replace(base.topo, monitor_frames=f)) for f in ("accepted", "all")
    }


def run_cell(obs, configs: dict[str, LocalizerConfig]) -> dict[str, float]:
    """``{"mode variant": along-track mean error (m)}`` of one cell."""
    out = {}
    for mode in MODES:
        for label, policy, frames in VARIANTS:
            m = run_policy(obs, policy, mode=mode, config=configs[frames]).metrics
            out[f"{mode} {label}"] = float(m["along_track_mean_m"])
    return out


def table(cells: dict[str, dict[str, float]]) -> str:
    cols = [f"{m} {v[0]}" for m in MODES for v in VARIANTS]
    lines = ["| cell | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(f"{row[c]:.2f}" for c in cols) + " |" for name, row in cells.items()]
    return "\n".join(lines)


def summary(by_set: dict[str, dict[str, dict[str, float]]]) -> str:
    lines = ["| set | mode | " + " | ".join(f"{v[0]}: mean / max / cells > 1 m" for v in VARIANTS) + " |"]
    lines.append("|---|---|" + "---|" * len(VARIANTS))
    for name, cells in by_set.items():
        for mode in MODES:
            parts = []
            for label, _, _ in VARIANTS:
                x = np.array([row[f"{mode} {label}"] for row in cells.values()])
                parts.append(f"{x.mean():.2f} / {x.max():.2f} / {int((x > 1.0).sum())} of {len(x)}")
            lines.append(f"| {name} | {mode} | " + " | ".join(parts) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, (*DEFAULT_ROWS, "campus-long"))
    ap.add_argument("--seeds", default="0,1,2", help="world seeds, comma-separated")
    ap.add_argument("--nordland", action="store_true", help="also the Nordland test route (needs ../shared/data)")
    ap.add_argument("--out", help="folder for topo_monitor.md and topo_monitor.json")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    t0 = time.perf_counter()
    rows, monitor = world_arguments(ap, args)
    configs = _configs()
    by_set: dict[str, dict[str, dict[str, float]]] = {}
    text = []
    for seed in [int(s) for s in args.seeds.split(",") if s]:
        cells: dict[str, dict[str, float]] = {}
        for i_row, name in enumerate(rows):
            obs = world_observations(name, seed, monitor)
            for hz in RATES_HZ:
                for q in ODOMETRY:
                    cells[f"{name} {hz:g} Hz {q}"] = run_cell(cell_observations(obs, i_row, hz, q, seed), configs)
        by_set[f"seed {seed}"] = cells
        text += [f"## Seed {seed}", "", table(cells), ""]
        print(text[-2], flush=True)
    if args.nordland:
        from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

        route_monitor = train_route_monitor([nordland_pair(0, 1, 1788)], epochs=50)
        cells = {
            f"nordland {odo}": run_cell(nordland_route(odo, monitor=route_monitor), configs)
            for odo in ("default", "better")
        }
        by_set["Nordland"] = cells
        text += ["## Nordland test route (places 1788-3575)", "", table(cells), ""]
        print(text[-2], flush=True)
    text += [
        "## Summary (along-track mean error per cell, m)",
        "",
        summary(by_set),
        "",
        f"total {time.perf_counter() - t0:.0f} s",
    ]
    print("\n".join(text[-4:]))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_file(out / "topo_monitor.md") as tmp:
            Path(tmp).write_text("\n".join(text) + "\n")
        write_json(out / "topo_monitor.json", by_set)
    return 0


if __name__ == "__main__":
    sys.exit(main())
