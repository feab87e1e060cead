"""Is each localizer's own sigma honest? ``python -m benchmarks.sigma_coverage``.

``python -m benchmarks.sigma_coverage [--monitor mlp.npz] [--seed 2] [--rows a,b] [--nordland]``

For each policy that reports a position sigma, causal and smoothed, at the worlds' own 10 Hz and odometry: the
share of evaluated frames whose position error is within 3 of the estimate's own sigmas (``within_3_sigma``:
0.989 where the sigma is right, :data:`~vprfuse.fusion.evaluation.metrics.WITHIN_3_SIGMA_EXPECTED`), the median
sigma (m) and the along-track mean error (m). ``--nordland`` adds the Nordland test route (summer reference, winter
query, HOG, both odometry settings; needs ``../shared/data``). The default seed, 2, is not the one anything was
tuned on.
"""

from __future__ import annotations

import argparse
import logging
import math

from benchmarks.stress_matrix import (
    add_world_arguments,
    policy_rows,
    print_table_header,
    world_arguments,
    world_observations,
)
from vprfuse.fusion.evaluation.compare import PolicyResult

POLICIES = ("ungated", "gated", "gated+cauchy", "gnc", "oracle", "ekf-gated+chi2", "topo", "topo+graph")
DEFAULT_ROWS = ("campus-adverse", "corridor-normal", "corridor-adverse")


def _cell(result: PolicyResult) -> str:
    m = result.metrics
    cov, sig, err = (m.get(k, math.nan) for k in ("within_3_sigma", "position_sigma_median_m", "along_track_mean_m"))
    if not math.isfinite(err):
        return "not localized"
    return "no sigma" if not math.isfinite(cov) else f"{cov:.2f} / {sig:.2f} / {err:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, DEFAULT_ROWS, seed=2)
    ap.add_argument("--nordland", action="store_true", help="also the Nordland test route (needs ../shared/data)")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    rows, monitor = world_arguments(ap, args)
    print("Within 3 sigma (0.99 when honest) / median sigma (m) / along-track mean error (m)\n")
    print_table_header(POLICIES)
    for name in rows:
        policy_rows(f"{name} (seed {args.seed})", world_observations(name, args.seed, monitor), POLICIES, _cell)
    if args.nordland:
        from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

        route_monitor = train_route_monitor([nordland_pair(0, 1, 1788)])
        for odometry in ("default", "better"):
            policy_rows(
                f"Nordland, {odometry} odometry", nordland_route(odometry, monitor=route_monitor), POLICIES, _cell
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
