"""Standardised candidates for the topometric filter: ``observe(..., standardise=True)``.

``python -m benchmarks.topo_standardise [--monitor mlp.npz] [--seeds 0,1] [--lags 3,20] [--nordland] [--out DIR]``

Runs ``topo:vpr`` (no monitor) and ``topo`` on candidates ranked by raw distance (the default) and by each
reference's distance standardised over the earlier queries, with the queries of the last ``lag`` tolerances of
odometry left out of the statistics, for each lag of ``--lags``:

* on the stress matrix's rows (:mod:`benchmarks.stress_matrix`, the 12 cells of each: fix rate 10, 1, 0.2 Hz x good /
  poor odometry, causal and smooth), for each seed;
* with ``--nordland``, on both segments (places 0-1787 and 1788-3575) of six Nordland conditions: summer reference
  and winter query or the reverse, HOG, SAD or the learned ``cnn`` descriptor; the monitor of each condition is
  trained on places 0-1787 of that condition (so ``topo`` on that segment reads a monitor on its own training data).

Cells: along-track mean error (m); stress rows: mean / max over the row's cells and cells above 1 m.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from benchmarks.stress_matrix import DEFAULT_ROWS, ROWS, add_world_arguments, world_arguments
from vprfuse.fileio import atomic_file
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.evaluation.compare import run_policy
from vprfuse.fusion.evaluation.stress import ODOMETRY, RATES_HZ, cell_observations

POLICIES = ("topo:vpr", "topo")
MODES = ("causal", "smooth")
#: (reference, query) seasons and descriptor of each Nordland condition.
CONDITIONS = {
    "summer/winter hog": (("summer", "winter"), "hog"),
    "winter/summer hog": (("winter", "summer"), "hog"),
    "summer/winter sad": (("summer", "winter"), "sad"),
    "winter/summer sad": (("winter", "summer"), "sad"),
    "summer/winter cnn": (("summer", "winter"), "cnn"),
    "winter/summer cnn": (("winter", "summer"), "cnn"),
}


def variants(lags: list[float]) -> dict[str, dict]:
    """Variant label -> keyword arguments of :func:`observe`."""
    out: dict[str, dict] = {"raw": {}}
    for lag in lags:
        out[f"std lag {lag:g}"] = {"standardise": True, "lag_tolerances": lag}
    return out


def _observe(ref, qry, monitor, tol, kw: dict, metadata=None):
    kw = dict(kw)
    lag = kw.pop("lag_tolerances", None)
    if lag is not None:
        kw["standardise_lag_m"] = lag * tol
    return observe(ref, qry, {"monitor": monitor}, tol, metadata=metadata, **kw)


def _errors(obs) -> dict[str, float]:
    return {f"{p} {m}": float(run_policy(obs, p, m).metrics["along_track_mean_m"]) for p in POLICIES for m in MODES}


def stress_rows(seed: int, rows: list[str], monitor, kinds: dict[str, dict]) -> list[str]:
    """One markdown line per row and variant: mean / max / cells > 1 m per policy and mode."""
    lines = []
    for i_row, name in enumerate(rows):
        ref, qry, tol = ROWS[name](seed)
        for label, kw in kinds.items():
            obs = _observe(ref, qry, monitor, tol, kw)
            cells = [_errors(cell_observations(obs, i_row, hz, q, seed)) for hz in RATES_HZ for q in ODOMETRY]
            parts = []
            for key in cells[0]:
                x = np.array([c[key] for c in cells])
                parts.append(f"{x.mean():.2f} / {x.max():.2f} / {int((x > 1.0).sum())}")
            lines.append(f"| {seed} | {name} | {label} | " + " | ".join(parts) + " |")
            print(lines[-1], flush=True)
    return lines


def nordland_rows(kinds: dict[str, dict]) -> list[str]:
    """One markdown line per condition, segment and variant."""
    from vprfuse.fusion.evaluation.routes import nordland_pair, train_route_monitor

    lines = []
    for cond, (seasons, desc) in CONDITIONS.items():
        monitor = train_route_monitor([nordland_pair(0, 1, 1788, descriptor=desc, seasons=seasons)], epochs=50)
        for segment, (start, seed) in (("0-1787 (monitor's)", (0, 1)), ("1788-3575", (1788, 2))):
            pair = nordland_pair(start, seed, 1788, descriptor=desc, seasons=seasons)
            for label, kw in kinds.items():
                obs = _observe(pair.reference, pair.query, monitor, pair.tolerance_m, kw)
                e = _errors(obs)
                lines.append(f"| {cond} | {segment} | {label} | " + " | ".join(f"{v:.2f}" for v in e.values()) + " |")
                print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, (*DEFAULT_ROWS, "campus-long"))
    ap.add_argument("--seeds", default="0,1", help="world seeds, comma-separated ('' for none)")
    ap.add_argument("--lags", default="3,20", help="lags to try, tolerances of odometry, comma-separated")
    ap.add_argument("--nordland", action="store_true", help="also the six Nordland conditions (needs ../shared/data)")
    ap.add_argument("--out", help="folder for topo_standardise.md")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    t0 = time.perf_counter()
    kinds = variants([float(x) for x in args.lags.split(",") if x])
    cols = " | ".join(f"{p} {m}" for p in POLICIES for m in MODES)
    text = []
    seeds = [int(s) for s in args.seeds.split(",") if s]
    if seeds:
        rows, monitor = world_arguments(ap, args)
        head = f"| seed | row | candidates | {cols} |"
        text += ["## Stress rows: mean / max / cells > 1 m over 12 cells", "", head, "|---" * (3 + 4) + "|"]
        print("\n".join(text), flush=True)
        for seed in seeds:
            text += stress_rows(seed, rows, monitor, kinds)
    if args.nordland:
        head = f"| condition (reference/query descriptor) | places | candidates | {cols} |"
        text += ["", "## Nordland: along-track mean error (m)", "", head, "|---" * (3 + 4) + "|"]
        print("\n".join(text[-4:]), flush=True)
        text += nordland_rows(kinds)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_file(out / "topo_standardise.md") as tmp:
            tmp.write_text("\n".join(text) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
