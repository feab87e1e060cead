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

from benchmarks.stress_matrix import ROWS, add_world_arguments, world_arguments
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.core.policies import get_policy
from vprfuse.fusion.evaluation.compare import run_policy

POLICIES = ("ungated", "gated", "gated+cauchy", "gnc", "oracle", "ekf-gated+chi2", "topo", "topo+graph")
DEFAULT_ROWS = ("campus-adverse", "corridor-normal", "corridor-adverse")


def _rows(label: str, obs: VPRObservations) -> list[str]:
    lines = []
    for mode in ("causal", "smooth"):
        cells = []
        for p in POLICIES:
            if mode not in get_policy(p).modes:
                cells.append("–")
                continue
            m = run_policy(obs, p, mode).metrics
            cov, sig, err = (
                m.get(k, math.nan) for k in ("within_3_sigma", "position_sigma_median_m", "along_track_mean_m")
            )
            if not math.isfinite(err):
                cells.append("not localized")
            else:
                cells.append("no sigma" if not math.isfinite(cov) else f"{cov:.2f} / {sig:.2f} / {err:.2f}")
        lines.append(f"| {label} | {mode} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, DEFAULT_ROWS)
    ap.add_argument("--seed", type=int, default=2, help="world seed")
    ap.add_argument("--nordland", action="store_true", help="also the Nordland test route (needs ../shared/data)")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    rows, monitor = world_arguments(ap, args)
    print("Within 3 sigma (0.99 when honest) / median sigma (m) / along-track mean error (m)\n")
    print("| world | mode | " + " | ".join(POLICIES) + " |\n|" + "---|" * (len(POLICIES) + 2))
    for name in rows:
        ref, qry, tol = ROWS[name](args.seed)
        _rows(f"{name} (seed {args.seed})", observe(ref, qry, {"monitor": monitor}, tol, progress=False))
    if args.nordland:
        from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

        route_monitor = train_route_monitor([nordland_pair(0, 1, 1788)])
        for odometry in ("default", "better"):
            _rows(f"Nordland, {odometry} odometry", nordland_route(odometry, monitor=route_monitor))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
