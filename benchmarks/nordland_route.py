"""The Nordland route table, where most matches are wrong:
``python -m benchmarks.nordland_route [--quick] [--kidnap] [--solve-further]``.

The MLP monitor is trained on Nordland places 0-1787 (summer reference, winter query, HOG, odometry seed 1) and
every policy runs on places 1788-3575 (seed 2) with the loader's default odometry and with a better one (1 % scale
error, 0.02 deg/m heading drift), causal and smoothed. Cells: along-track error mean / max, metres; a cell marked
``*`` recovered from a solver failure (listed below the table). ``--kidnap`` adds the re-localization cases, each at
five places along the route: the query starts there, loses its images for 200 m, or is carried 200 m with no
odometry; the table gives the distance driven after the event until the error stays within tolerance for 20 m
(median / max of the five). ``--solve-further`` re-solves the Gaussian policies' smoothing much closer to their
optimum, to tell LM stopping early from the optimum itself, and once more from the ground truth, to see where
the optimum nearest the truth lies. ``--reverse`` (winter reference, summer query) and
``--descriptor sad|cnn`` run the same table on conditions the topometric defaults were not chosen on. Below the
table: each graph policy's fix-model check (share of its fixes outside their noise's 99 % region at the estimate,
``info["fixes_outside_bound"]``). Needs ``../shared/data``.
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import numpy as np

from vprfuse.fusion.core.batch import solve_batch
from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig
from vprfuse.fusion.core.observations import Estimate
from vprfuse.fusion.core.policies import get_policy
from vprfuse.fusion.core.problem import build_problem
from vprfuse.fusion.evaluation.compare import PolicyResult, run_policy
from vprfuse.fusion.evaluation.metrics import along_track_from_arclength_m, evaluate
from vprfuse.fusion.evaluation.routes import (
    image_gap,
    kidnap,
    nordland_pair,
    nordland_route,
    relocalization_distance_m,
    start_midway,
    train_route_monitor,
)
from vprfuse.integrity.precision_recall import confusion

#: The issue's columns, then the topometric policies and two more baselines.
POLICIES = (
    "ungated",
    "gated",
    "soft",
    "robust:cauchy",
    "gated+cauchy",
    "oracle",
    "ekf-gated+chi2",
    "hoq",
    "topo:vpr",
    "topo",
    "topo+graph",
)
KIDNAP_POLICIES = ("topo", "topo+graph", "gated+cauchy", "ekf-gated+chi2")


def _cell(m: dict[str, float], recovered: bool) -> str:
    mean, mx = m["along_track_mean_m"], m["along_track_max_m"]
    if not math.isfinite(mean):
        return "not localized"
    return f"{mean:.1f} / {mx:.0f}" + (" *" if recovered else "")


def along_track_all_frames(result, obs) -> np.ndarray:
    """Per-frame along-track error (m); for the topometric filter also before it reports itself localized."""
    s = result.estimate.info.get("arclength_m")
    if s is None:
        return result.along_track_m
    return along_track_from_arclength_m(np.asarray(s), obs.gt_xyyaw[:, :2], obs.ref_xyyaw[:, :2])


#: The least-squares policies whose smoothed answer ``--solve-further`` re-solves.
GAUSSIAN = ("ungated", "gated")
#: The robust graph policies whose smoothing ``--solve-further`` also runs with diagonal damping alone.
ROBUST = ("robust:cauchy", "gated+cauchy")


def _from_truth(obs, policy: str, config: LocalizerConfig) -> tuple[float, dict]:
    """Smooth ``policy`` started at the ground truth itself (a diagnostic no user can run): where does its model's
    nearest optimum lie? Along-track mean (m) and the solve's info (``start_cost`` is the objective at the truth)."""
    pb = build_problem(obs, get_policy(policy), config)
    est, _, _, info = solve_batch(pb, obs.gt_xyyaw[pb.f0 :].copy(), [])
    xyyaw = np.full((len(obs), 3), np.nan)
    xyyaw[pb.f0 :] = est
    localized = np.arange(len(obs)) >= pb.f0
    return evaluate(Estimate(obs.times_s, xyyaw, localized), obs)["along_track_mean_m"], info


def _solve_further(logs: dict, table: dict[tuple[str, str, str], PolicyResult]) -> None:
    """Is the Gaussian policies' smoothed along-track loss LM stopping early? Solve them much further and see.

    ``table``: the main table's results by (odometry, mode, policy), reused; a policy not in it is run here."""

    def ran(odometry: str, mode: str, p: str) -> PolicyResult:
        if (odometry, mode, p) not in table:
            table[odometry, mode, p] = run_policy(logs[odometry], p, mode)
        return table[odometry, mode, p]

    further = LocalizerConfig(graph=GraphConfig(diagonal_damping=True, max_iterations=1000, relative_error_tol=1e-8))
    print(
        "\nGaussian policies solved further (diagonal damping, up to 1000 LM iterations, relative tolerance 1e-8): "
        "along-track mean (m), objective, iterations\n"
    )
    print(
        "| odometry | policy | causal | smooth (default LM) | smooth (solved further) | solved further from the "
        "ground truth (objective there) |\n|---|---|---|---|---|---|"
    )
    for odometry, obs in logs.items():
        for p in GAUSSIAN:
            causal, smooth = ran(odometry, "causal", p), ran(odometry, "smooth", p)
            r = run_policy(obs, p, "smooth", further)
            t_along, t_info = _from_truth(obs, p, further)
            d, f = smooth.estimate.info, r.estimate.info
            print(
                f"| {odometry} | {p} | {causal.metrics['along_track_mean_m']:.1f} | "
                f"{smooth.metrics['along_track_mean_m']:.1f} ({d['final_cost']:.3g}, {d['iterations']}) | "
                f"{r.metrics['along_track_mean_m']:.1f} ({f['final_cost']:.3g}, {f['iterations']}) | "
                f"{t_along:.1f} ({t_info['final_cost']:.3g}, {t_info['iterations']}; {t_info['start_cost']:.3g}) |",
                flush=True,
            )
    damped = LocalizerConfig(graph=GraphConfig(diagonal_damping=True))
    print(
        "\nDiagonal damping alone (default 100 iterations) on the other graph policies, smoothed: along-track mean (m) "
        "and objective, default LM -> damped\n"
    )
    print("| odometry | policy | default LM | damped |\n|---|---|---|---|")
    for odometry, obs in logs.items():
        for p in ROBUST:
            a, b = ran(odometry, "smooth", p), run_policy(obs, p, "smooth", damped)
            cells = [f"{r.metrics['along_track_mean_m']:.1f} ({r.estimate.info['final_cost']:.4g})" for r in (a, b)]
            print(f"| {odometry} | {p} | " + " | ".join(cells) + " |", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="600 places, 10 training epochs (a smoke run)")
    ap.add_argument("--kidnap", action="store_true", help="also the re-localization cases")
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument(
        "--solve-further",
        action="store_true",
        help="also smooth the Gaussian policies much closer to their optimum (diagonal damping, 1000 iterations)",
    )
    ap.add_argument(
        "--descriptor", default="hog", help="image descriptor of the monitor and the matching (hog, sad, cnn, ...)"
    )
    ap.add_argument(
        "--reverse", action="store_true", help="winter reference and summer query (monitor trained the same way)"
    )
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)  # recoveries are listed below the table instead
    n_places = 600 if args.quick else 1788
    policies = args.policies.split(",")
    seasons = ("winter", "summer") if args.reverse else ("summer", "winter")
    t0 = time.perf_counter()
    train = nordland_pair(0, 1, n_places, descriptor=args.descriptor, seasons=seasons)
    monitor = train_route_monitor([train], epochs=10 if args.quick else 50)
    print(
        f"{seasons[0]} reference, {seasons[1]} query, {args.descriptor}: "
        f"monitor trained in {time.perf_counter() - t0:.0f} s"
    )
    header = "| odometry | mode | " + " | ".join(policies) + " |"
    lines = [header, "|" + "---|" * (len(policies) + 2)]
    events: list[str] = []
    worse: dict[str, list[str]] = {}
    outside: dict[str, list[str]] = {}
    table: dict[tuple[str, str, str], PolicyResult] = {}
    logs = {}
    for odometry in ("default", "better"):
        obs = nordland_route(
            odometry, monitor=monitor, n_places=n_places, start=n_places, descriptor=args.descriptor, seasons=seasons
        )
        logs[odometry] = obs
        if odometry == "default":
            acc = obs.verdicts["monitor"]
            good = obs.verdicts["oracle"]
            print(
                f"test route: {len(obs)} frames, {good.mean():.1%} of best matches in tolerance; monitor accepts "
                f"{acc.mean():.1%} at precision {confusion(acc, good).precision:.2f}"
            )
        means: dict[str, dict[str, float]] = {}
        for mode in ("causal", "smooth"):
            cells = []
            for p in policies:
                r = table[odometry, mode, p] = run_policy(obs, p, mode)
                ev = r.estimate.info.get("solver_events", [])
                events += [f"{odometry} {mode} {p}: {e['stage']}: {e['error']} -> {e['action']}" for e in ev]
                cells.append(_cell(r.metrics, bool(ev)))
                share = r.estimate.info.get("fixes_outside_bound", math.nan)
                if math.isfinite(share):
                    outside.setdefault(f"{odometry} {mode}", []).append(f"{p} {share:.1%}")
                for metric in ("along_track_mean_m", "ape_rmse_m"):
                    means.setdefault((metric, p), {})[r.estimate.mode] = r.metrics[metric]
            lines.append(f"| {odometry} | {mode} | " + " | ".join(cells) + " |")
        for (metric, p), m in means.items():
            if "causal" in m and "smooth" in m and m["smooth"] > m["causal"]:
                worse.setdefault(metric, []).append(
                    f"{odometry} {p}: smooth {m['smooth']:.1f} m > causal {m['causal']:.1f} m"
                )
    print("\nAlong-track error, mean / max (m):\n")
    print("\n".join(lines))
    print(f"\nsolver recoveries ({len(events)}):" + "".join(f"\n  {e}" for e in events))
    print("\nfixes outside the 99 % region of their noise at the estimate (about 1 % or less where the model fits):")
    for key, shares in outside.items():
        print(f"  {key}: " + ", ".join(shares))
    for metric, label in (("along_track_mean_m", "along-track mean"), ("ape_rmse_m", "2-D APE RMSE")):
        print(f"smooth worse than causal ({label}): " + ("; ".join(worse.get(metric, [])) or "none"))
    if args.solve_further:
        _solve_further(logs, table)
    if args.kidnap:
        obs = logs["default"]
        route_m = float(obs.odometer_m[-1])
        starts = np.linspace(0.1, 0.7, 5)  # five places along the route for each case
        cases = {
            "starts midway": [(start_midway(obs, int(f * len(obs))), 0) for f in starts],
            "200 m without images": [image_gap(obs, f * route_m, 200.0) for f in starts],
            "carried 200 m (kidnap)": [kidnap(obs, f * route_m, 200.0) for f in starts],
        }
        print(
            "\nRe-localization (default odometry), five places along the route per case: metres driven after the "
            "event until the along-track error stays within tolerance for 20 m, median / max\n"
        )
        print("| case | mode | " + " | ".join(KIDNAP_POLICIES) + " |")
        print("|" + "---|" * (len(KIDNAP_POLICIES) + 2))
        for name, runs in cases.items():
            for mode in ("causal", "smooth"):
                cells = []
                for p in KIDNAP_POLICIES:
                    dist = []
                    for o, event in runs:
                        r = run_policy(o, p, mode)
                        err = along_track_all_frames(r, o)
                        dist.append(relocalization_distance_m(err, o.odometer_m, event, o.tolerance_m))
                    med, worst = float(np.median(dist)), float(np.max(dist))
                    cells.append(" / ".join("never" if not math.isfinite(v) else f"{v:.0f}" for v in (med, worst)))
                print(f"| {name} | {mode} | " + " | ".join(cells) + " |", flush=True)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
