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

from benchmarks.stress_matrix import add_world_arguments, world_arguments, world_observations
from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.core.policies import get_policy
from vprfuse.fusion.evaluation.compare import run_policy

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


def _metrics(obs: VPRObservations, policy: str, mode: str, config: LocalizerConfig | None) -> str:
    m = run_policy(obs, policy, mode, config).metrics
    err, cov = m["along_track_mean_m"], m.get("within_3_sigma", math.nan)
    return "not localized" if not math.isfinite(err) else f"{err:.2f} ({cov:.2f})"


def _rows(label: str, obs: VPRObservations, policies: tuple[str, ...]) -> None:
    for mode in ("causal", "smooth"):
        cells = []
        for p in policies:
            if mode not in get_policy(p).modes:
                cells.append("–")
                continue
            cells.append(f"{_metrics(obs, p, mode, WITHOUT)} → {_metrics(obs, p, mode, WITH_BIAS)}")
        print(f"| {label} | {mode} | " + " | ".join(cells) + " |", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, DEFAULT_ROWS)
    ap.add_argument("--seed", type=int, default=2, help="world seed")
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--nordland", action="store_true", help="also the Nordland test route (needs ../shared/data)")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="Nordland conditions (reference/query/desc)")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    policies = tuple(p for p in args.policies.split(",") if p)
    rows, monitor = world_arguments(ap, args)
    print("Along-track mean error, m (within 3 sigma): without -> with the odometry bias estimated\n")
    print("| log | mode | " + " | ".join(policies) + " |\n|" + "---|" * (len(policies) + 2))
    for name in rows:
        _rows(f"{name} (seed {args.seed})", world_observations(name, args.seed, monitor), policies)
    if args.nordland:
        from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

        for condition in args.conditions.split(","):
            ref, qry, descriptor = condition.split("/")
            seasons = (ref, qry)
            route_monitor = train_route_monitor([nordland_pair(0, 1, 1788, descriptor=descriptor, seasons=seasons)])
            for odometry in ("default", "better"):
                obs = nordland_route(odometry, monitor=route_monitor, descriptor=descriptor, seasons=seasons)
                _rows(f"Nordland {condition}, {odometry} odometry", obs, policies)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
