"""Topometric filter speed beside the graph policies on the same log: ``python -m benchmarks.bench_topo [--quick]``.

The log (:func:`vprfuse.fusion.evaluation.simulation.simulate_route_log`): one hour at 10 Hz (36,000 frames) along a
3.6 km curvy route taught by 4,000 reference frames, drifting wheel odometry, 256 nearest references per frame of
which 30 % of best matches are in tolerance, a simulated monitor. Every policy runs on the same observations; the
table gives wall time, the multiple of real time (3,600 s / wall) and the along-track error.

Target: ``topo`` >= 1,000x real time, causal and smooth.
"""

from __future__ import annotations

import argparse
import logging

from benchmarks.timing import best_of
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.evaluation.compare import markdown_table
from vprfuse.fusion.evaluation.metrics import evaluate
from vprfuse.fusion.evaluation.simulation import simulate_route_log

#: (policy, mode) rows: the topometric policies and the graph and filter baselines on the same log.
ROWS = (
    ("topo", "causal"),
    ("topo", "smooth"),
    ("topo+graph", "causal"),
    ("topo+graph", "smooth"),
    ("gated+cauchy", "causal"),
    ("gated+cauchy", "smooth"),
    ("ekf-gated+chi2", "causal"),
    ("hoq", "causal"),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="a 3,000-frame log, one repeat (a smoke run)")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)  # solver recoveries on gated logs are expected here
    n = 3_000 if args.quick else 36_000
    n_ref = 400 if args.quick else 4_000
    repeats = 1 if args.quick else args.repeats
    obs = simulate_route_log(n, n_ref)
    duration = float(obs.times_s[-1] - obs.times_s[0])
    print(
        f"log: {n} frames ({duration:.0f} s at 10 Hz), {n_ref} references, {obs.candidates.k} candidates/frame, "
        f"{obs.verdicts['oracle'].mean():.0%} of best matches in tolerance"
    )
    rows = {}
    for policy, mode in ROWS:
        box = {}

        def run(policy=policy, mode=mode, box=box):
            box["est"] = localize(obs, policy, mode)

        wall = best_of(run, repeats)
        m = evaluate(box["est"], obs, along_track="polyline")
        rows[f"{policy} {mode}"] = {
            "wall_s": wall,
            "x_real_time": duration / wall,
            "along_track_mean_m": m["along_track_mean_m"],
            "along_track_max_m": m["along_track_max_m"],
        }
        print(f"  {policy} {mode}: {wall:.2f} s", flush=True)
    print(markdown_table(rows, ("wall_s", "x_real_time", "along_track_mean_m", "along_track_max_m"), key="policy"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
