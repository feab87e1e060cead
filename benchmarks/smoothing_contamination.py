"""When does smoothing beat its own causal pass? ``python -m benchmarks.smoothing_contamination``.

``python -m benchmarks.smoothing_contamination [--monitor mlp.npz] [--rows a,b] [--seed 2] [--nordland] [--draws 3]``

The gate's fixes are set by hand to a chosen precision: every frame whose VPR match is truly in tolerance, plus
wrong matches drawn at random (``--draws`` draws per precision) until the share of right ones is the row's
precision. The last two rows of each log have the monitor's own precision, first with the wrong fixes drawn at
random, then the monitor's own gate (its wrong fixes come in runs, where the route looks like another place). The
same fixes go to ``gated`` (Gaussian) and ``gated+cauchy`` (a Cauchy kernel). Each cell: along-track mean error
causal -> smoothed (m, median over the draws) and the draws in which smoothing is at most its causal pass. Logs:
the stress matrix's worlds at ``--seed`` (default 2, nothing was tuned on it) and, with ``--nordland``, the
Nordland test route with both odometry settings (monitor trained on places 0-1787).
Nothing here was fitted to the table.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace

import numpy as np

from benchmarks.stress_matrix import add_world_arguments, world_arguments, world_observations
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.evaluation.compare import run_policy
from vprfuse.integrity.precision_recall import confusion

POLICIES = ("gated", "gated+cauchy")
PRECISIONS = (1.0, 0.99, 0.97, 0.95, 0.9, 0.8)
DEFAULT_ROWS = ("campus-long", "corridor-adverse")


def with_precision(obs: VPRObservations, precision: float, seed: int) -> VPRObservations:
    """``obs`` with its ``monitor`` verdicts replaced: every in-tolerance frame, plus random wrong ones to
    ``precision`` (as many as there are, where there are too few)."""
    right = obs.verdicts["oracle"]
    wrong = np.flatnonzero(~right)
    k = len(wrong) if precision <= 0 else min(len(wrong), int(round(right.sum() * (1.0 - precision) / precision)))
    gate = right.copy()
    gate[np.random.default_rng(seed).choice(wrong, k, replace=False)] = True
    return replace(obs, verdicts={**obs.verdicts, "monitor": gate})


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of draws, got {text}")
    return n


def _precision(obs: VPRObservations) -> float:
    """The gate's precision (NaN where it accepts nothing)."""
    return confusion(obs.verdicts["monitor"], obs.verdicts["oracle"]).precision


def _cell(pairs: list[tuple[float, float]]) -> str:
    causal, smooth = np.median(np.asarray(pairs), axis=0)
    wins = sum(s <= c for c, s in pairs)
    return f"{causal:.1f} -> {smooth:.1f} ({wins}/{len(pairs)})"


def rows_for(label: str, obs: VPRObservations, draws: int) -> list[str]:
    """The table's rows for one log: each precision, then the monitor's own gate."""
    cases = [(f"{p:.2f}", p, [with_precision(obs, p, d) for d in range(1 if p == 1.0 else draws)]) for p in PRECISIONS]
    own = _precision(obs)
    # the monitor's precision with the wrong fixes at random, then the monitor's own (whose wrong fixes come in runs)
    if 0.0 < own < 1.0:
        cases.append((f"{own:.2f}, random", own, [with_precision(obs, own, d) for d in range(draws)]))
    gate = f"{own:.2f}, the monitor's gate" if obs.verdicts["monitor"].any() else "the monitor's gate (accepts none)"
    cases.append((gate, None, [obs]))
    lines = []
    for name, target, logs in cases:
        reached = float(np.mean([_precision(o) for o in logs]))
        if target is not None and abs(reached - target) > 0.005:
            name += f" (reached {reached:.2f}: too few wrong matches)"
        cells = []
        for p in POLICIES:
            pairs = []
            for o in logs:
                c, s = (run_policy(o, p, m).metrics["along_track_mean_m"] for m in ("causal", "smooth"))
                pairs.append((c, s))
            cells.append(_cell(pairs))
        lines.append(f"| {label} | {name} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_world_arguments(ap, DEFAULT_ROWS, seed=2)
    ap.add_argument("--nordland", action="store_true", help="also the Nordland test route (needs ../shared/data)")
    ap.add_argument("--draws", type=_positive, default=3, help="random draws of the wrong fixes per precision")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    rows, monitor = world_arguments(ap, args)
    print("| log | precision | " + " | ".join(POLICIES) + " |\n|" + "---|" * (len(POLICIES) + 2))
    for name in rows:
        rows_for(f"{name} (seed {args.seed})", world_observations(name, args.seed, monitor), args.draws)
    if args.nordland:
        from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

        route_monitor = train_route_monitor([nordland_pair(0, 1, 1788)], epochs=50)
        for odometry in ("default", "better"):
            rows_for(f"Nordland, {odometry} odometry", nordland_route(odometry, monitor=route_monitor), args.draws)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
