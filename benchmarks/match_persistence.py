"""How persistent and how self-consistent wrong VPR matches are: ``python -m benchmarks.match_persistence``.

``python -m benchmarks.match_persistence [--monitor mlp.npz] [--seed 0] [--rows a,b] [--nordland]``

The topometric filter multiplies one likelihood per look at the scene as if looks were independent. This measures
how far they are from it on the stress matrix's worlds (and with ``--nordland`` the Nordland test route of issue
13), for a frame and the first frame 2 and 10 tolerances of odometry later: the share of wrong best matches; the
chance that the later match is wrong too when the first is; and, of those wrong pairs, the share whose two matched
references lie as far apart along the reference as the query drove (within one tolerance), i.e. a wrong hypothesis
that the odometry confirms. A frame is wrong when its match is out of tolerance (the ``oracle`` verdict).
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from benchmarks.stress_matrix import DEFAULT_ROWS, add_world_arguments, world_arguments, world_observations
from vprfuse.fusion.core.observations import VPRObservations

#: How far apart the two frames of a pair are, in tolerances of odometry.
LAGS = (2, 10)


def persistence(obs: VPRObservations, lag: float) -> tuple[float, float, float]:
    """(share wrong, P(wrong at k' | wrong at k), share of wrong pairs the odometry confirms); k' is the first frame
    ``lag`` tolerances of odometry after k."""
    wrong = ~obs.verdicts["oracle"]
    odo = obs.odometer_m
    later = np.searchsorted(odo, odo + lag * obs.tolerance_m)
    k = np.flatnonzero(later < len(obs))
    k2 = later[k]
    first, second = wrong[k], wrong[k2]
    s = obs.ref_arclength_m[obs.match_index]
    confirmed = np.abs((s[k2] - s[k]) - (odo[k2] - odo[k])) <= obs.tolerance_m
    both = first & second
    return float(wrong.mean()), float(second[first].mean()), float(confirmed[both].mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, (*DEFAULT_ROWS, "campus-long"), seed=0)
    ap.add_argument("--nordland", action="store_true", help="also the Nordland test route (needs ../shared/data)")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    rows, monitor = world_arguments(ap, args)
    logs: dict[str, VPRObservations] = {}
    for name in rows:
        logs[f"{name} (seed {args.seed})"] = world_observations(name, args.seed, monitor)
    if args.nordland:
        from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

        route_monitor = train_route_monitor([nordland_pair(0, 1, 1788)], epochs=50)
        logs["Nordland test route"] = nordland_route("default", monitor=route_monitor)
    header = ["world", "wrong"]
    for lag in LAGS:
        header += [f"wrong again {lag} tol later", f"of those, odometry-confirmed ({lag} tol)"]
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for name, obs in logs.items():
        cells = []
        for lag in LAGS:
            share, again, confirmed = persistence(obs, lag)
            cells += [f"{again:.0%}", f"{confirmed:.0%}"]
        print(f"| {name} | {share:.0%} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
