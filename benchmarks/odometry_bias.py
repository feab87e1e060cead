"""Does estimating the odometry bias pay? ``python -m benchmarks.odometry_bias``.

``python -m benchmarks.odometry_bias [--monitor mlp.npz] [--rows a,b] [--seed 2] [--nordland] [--conditions ...]``

Each cell is one policy with ``GraphConfig.odometry_bias`` False -> True (the causal graph also estimates the
odometry's scale and heading-rate bias, :mod:`vprfuse.fusion.core.odometry_bias`, and smoothing takes that estimate
as known; by default only ``topo+graph`` does): along-track mean error (m) and
``within_3_sigma`` (0.99 where the sigma is honest). Rows: the stress matrix's worlds at ``--seed`` (default 2,
nothing was tuned on it) and, with ``--nordland``, the Nordland test route under each of ``--conditions``
(``season/season/descriptor``, reference first; monitor trained on places 0-1787 of the same condition), both
odometry settings. The bias model's prior and random walk are ``OdometryNoise``'s defaults, set from what wheel
odometry does, not fitted to any of these rows.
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
from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.evaluation.compare import PolicyResult, run_policy

POLICIES = ("topo+graph", "oracle", "gated+cauchy", "gated")
DEFAULT_ROWS = ("campus-adverse", "corridor-normal", "corridor-adverse", "campus-long")
CONDITIONS = (
    "summer/winter/hog",
    "winter/summer/hog",
    "summer/winter/sad",
    "winter/summer/sad",
    "summer/winter/cnn",
    "winter/summer/cnn",
)
WITHOUT = LocalizerConfig(graph=GraphConfig(odometry_bias=False))
WITH_BIAS = LocalizerConfig(graph=GraphConfig(odometry_bias=True))


def _both(obs: VPRObservations, policy: str, mode: str) -> tuple[PolicyResult, PolicyResult]:
    return run_policy(obs, policy, mode, WITHOUT), run_policy(obs, policy, mode, WITH_BIAS)


def _metrics(result: PolicyResult) -> str:
    err, cov = result.metrics["along_track_mean_m"], result.metrics.get("within_3_sigma", math.nan)
    return "not localized" if not math.isfinite(err) else f"{err:.2f} ({cov:.2f})"


def _cell(results: tuple[PolicyResult, PolicyResult]) -> str:
    return " → ".join(_metrics(r) for r in results)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, DEFAULT_ROWS, seed=2)
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--nordland", action="store_true", help="also the Nordland test route (needs ../shared/data)")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="Nordland conditions (reference/query/desc)")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    policies = tuple(p for p in args.policies.split(",") if p)
    rows, monitor = world_arguments(ap, args)
    print("Along-track mean error, m (within 3 sigma): without -> with the odometry bias estimated\n")
    print_table_header(policies, first="log")
    for name in rows:
        obs = world_observations(name, args.seed, monitor)
        policy_rows(f"{name} (seed {args.seed})", obs, policies, _cell, run=_both)
    if args.nordland:
        from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

        for condition in args.conditions.split(","):
            ref, qry, descriptor = condition.split("/")
            seasons = (ref, qry)
            route_monitor = train_route_monitor([nordland_pair(0, 1, 1788, descriptor=descriptor, seasons=seasons)])
            for odometry in ("default", "better"):
                obs = nordland_route(odometry, monitor=route_monitor, descriptor=descriptor, seasons=seasons)
                policy_rows(f"Nordland {condition}, {odometry} odometry", obs, policies, _cell, run=_both)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
