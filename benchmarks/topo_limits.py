"""Where the topometric filter loses to the factor graph: ``python -m benchmarks.topo_limits [--quick]``.

Simulated logs (:func:`vprfuse.fusion.evaluation.simulation.simulate_route_log`: 10 Hz, 1 m/s, drifting odometry, a
simulated VPR front end and monitor) in three cases, every policy on the same observations:

1. dense inliers: 95 % of best matches in tolerance (against the 30 % the filter was built for);
2. lateral offset: the query drives 2 m and 5 m left of the reference line (the images still recognise the place);
3. a loop off the reference: a 60 m detour the reference never saw (no match is right during it), then back on the
   route; the table gives the position error during the detour and the distance driven after rejoining until the
   along-track error stays within tolerance for 20 m.
"""

from __future__ import annotations

import argparse
import logging
import math

import numpy as np

from vprfuse.fusion.evaluation.compare import markdown_table, run_policy
from vprfuse.fusion.evaluation.routes import relocalization_distance_m
from vprfuse.fusion.evaluation.simulation import simulate_route_log

POLICIES = ("topo", "topo+graph", "gated+cauchy", "ekf-gated+chi2", "gated")


def _row(obs, policy: str, mode: str) -> dict[str, float]:
    m = run_policy(obs, policy, mode).metrics
    return {k: m[k] for k in ("along_track_mean_m", "cross_track_mean_m", "ape_rmse_m", "localized_fraction")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="a 2,000-frame log (a smoke run)")
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    n, n_ref = (2000, 200) if args.quick else (6000, 600)
    cols = ("along_track_mean_m", "cross_track_mean_m", "ape_rmse_m", "localized_fraction")

    print("## 1. Share of best matches in tolerance\n")
    for inlier in (0.3, 0.95):
        obs = simulate_route_log(n, n_ref, k=64, inlier=inlier, seed=11)
        for mode in ("causal", "smooth"):
            rows = {p: _row(obs, p, mode) for p in POLICIES}
            print(f"\n### {inlier:.0%} in tolerance, {mode}\n\n{markdown_table(rows, cols)}")

    print("\n## 2. Lateral offset from the reference line\n")
    for lateral in (2.0, 5.0):
        obs = simulate_route_log(n, n_ref, k=64, inlier=0.3, seed=12, lateral_m=lateral)
        for mode in ("causal", "smooth"):
            rows = {p: _row(obs, p, mode) for p in POLICIES}
            print(f"\n### {lateral:g} m left of the reference, {mode}\n\n{markdown_table(rows, cols)}")

    print("\n## 3. A 60 m loop off the reference\n")
    start = 0.4 * n * 0.1
    obs = simulate_route_log(n, n_ref, k=64, inlier=0.3, seed=13, detour=(start, 60.0))
    off = ~np.asarray(obs.metadata["on_route"])
    rejoin = int(np.flatnonzero(off)[-1]) + 1
    rows = {}
    for mode in ("causal", "smooth"):
        for p in POLICIES:
            r = run_policy(obs, p, mode)
            est = r.estimate
            pos_err = np.hypot(*(est.xyyaw[:, :2] - obs.gt_xyyaw[:, :2]).T)
            d = relocalization_distance_m(r.along_track_m, obs.odometer_m, rejoin, obs.tolerance_m)
            rows[f"{p} {mode}"] = {
                "error_during_detour_mean_m": float(np.nanmean(pos_err[off])),
                "relocalized_after_m": d if math.isfinite(d) else float("nan"),
                "along_track_mean_m": r.metrics["along_track_mean_m"],
            }
    print(markdown_table(rows, ("error_during_detour_mean_m", "relocalized_after_m", "along_track_mean_m")))
    print("\n(relocalized_after_m: '–' where it never stays within tolerance for 20 m)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
