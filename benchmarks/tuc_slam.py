"""A real robot's log end to end, the TUC SLAM "Corridor" sequence: ``python -m benchmarks.tuc_slam [--quick]``.

The sequence is imported as a matched log (``vprfuse import tuc-slam``: localization against the robot's own
earlier path, matches under 10 s or 5 m of odometry apart excluded, odometry variances read as a rate per second).
The score-only monitor is trained on the frames with ``--train-from <= t < --split`` and every policy runs on the
held-out frames with ``t >= --split`` (defaults 600 s and 1387 s, 60 % of the sequence's span), smoothed and causal.
Before 600 s the robot drives its first loop: no place has been seen before, so no match can be right, and a monitor
trained there learns that consistent matches are wrong ones (the first-loop figures are printed too).

Columns: APE RMSE / mean / max (m, unaligned, over the frames each policy localizes in the scoring window), share of
those frames under 2 m, the share localized, the gate's fix precision / recall (fixes in tolerance at 1 m), runtime.
Below: odometry only, anchored at the first frame's true pose and after a rigid 2-D alignment (the literature's
figure, 59.6 m on the whole sequence), and the oracle with the variances read per sample. Needs ``../shared/data``.
"""

from __future__ import annotations

import argparse
import logging
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from vprfuse.datasets.importers.tuc_slam import import_tuc_slam
from vprfuse.datasets.matched_log import MatchedLog, read_matched_log
from vprfuse.datasets.public import shared_data_root
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.observe import observe_log
from vprfuse.fusion.core.policies import POLICIES
from vprfuse.fusion.evaluation.compare import run_policy
from vprfuse.fusion.evaluation.metrics import ape_statistics
from vprfuse.integrity.log_features import log_features, log_labels
from vprfuse.integrity.log_training import train_log_monitor
from vprfuse.integrity.precision_recall import acceptance_metrics, average_precision

#: Policies that need a baseline monitor file (svm, np, nr) are left out: a matched log has no descriptors.
SKIP = ("svm", "np", "nr", "soft:mixture")
#: The targets this benchmark checks (docs/real_data.md §4).
ORACLE_SMOOTH_APE_M = 0.6
WITHIN_ORACLE = 1.2
GATE_PRECISION, GATE_RECALL = 0.9, 0.3
#: Policies that read the monitor (the "monitor-aware" ones the targets compare).
MONITOR_AWARE = ("gated", "gated+cauchy", "gated+gnc", "soft", "soft:inflate", "topo", "topo+graph", "hoq")


def rigid_fit_rmse(est_xy: np.ndarray, gt_xy: np.ndarray) -> float:
    """APE RMSE (m) after the rotation and translation that best align ``est_xy`` (N, 2) to ``gt_xy`` (N, 2)."""
    a = est_xy - est_xy.mean(axis=0)
    b = gt_xy - gt_xy.mean(axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt))
    rot = (u @ np.diag([1.0, d]) @ vt).T
    return float(np.sqrt(np.mean(np.sum((a @ rot.T - b) ** 2, axis=1))))


def odometry_only(log: MatchedLog) -> dict[str, float]:
    """Dead reckoning anchored at the first frame's true pose, and rigidly aligned: APE RMSE (m)."""
    inc = se2.increments(log.odom_xyyaw)
    poses = [log.gt_xyyaw[0]]
    for step in inc:
        poses.append(se2.compose(poses[-1], step))
    est = np.asarray(poses)
    return {
        "anchored_rmse": ape_statistics(est[:, :2], log.gt_xyyaw[:, :2])["rmse"],
        "aligned_rmse": rigid_fit_rmse(log.odom_xyyaw[:, :2], log.gt_xyyaw[:, :2]),
    }


def policies_for(mode: str) -> list[str]:
    return [p.name for p in POLICIES.values() if mode in p.modes and p.name not in SKIP]


def gate_quality(monitor, log: MatchedLog) -> dict[str, float]:
    x = log_features(log, [monitor.layout])[monitor.layout]
    y = log_labels(log)
    m = acceptance_metrics(monitor.predict(x), y)
    return {
        "precision": m["precision"],
        "recall": m["recall"],
        "ap": average_precision(monitor.predict_proba(x), y),
        "share": float(y.mean()),
    }


def row(name: str, res) -> str:
    m = res.metrics
    est, obs_gt = res.estimate, res.gt
    scored = res.evaluated & est.localized
    err = np.hypot(*(est.xyyaw[scored, :2] - obs_gt[scored, :2]).T)
    under = float(np.mean(err < 2.0)) if err.size else math.nan
    return (
        f"| {name} | {m.get('ape_rmse_m', math.nan):.2f} | {m.get('ape_mean_m', math.nan):.2f} | "
        f"{m.get('ape_max_m', math.nan):.2f} | {under:.2f} | {m.get('localized_fraction', math.nan):.2f} | "
        f"{m.get('fix_precision', math.nan):.2f} / {m.get('fix_recall', math.nan):.2f} | "
        f"{m.get('wall_s', math.nan):.2f} |"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a few policies only (a smoke run)")
    ap.add_argument("--train-from", type=float, default=600.0, help="first training frame, s (default 600)")
    ap.add_argument("--split", type=float, default=1387.0, help="held-out frames from here, s (default 1387)")
    ap.add_argument("--target-precision", type=float, default=0.9, help="the monitor's operating point")
    ap.add_argument("--min-inlier-share", type=float, default=None, help="the operating point's design share")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--seed-spread", type=int, default=0, metavar="N", help="also the held-out gate of the monitors of seeds 0..N-1"
    )
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    root = shared_data_root() / "tuc-slam"
    if not (root / "Corridor_Input.txt").exists():
        print(f"TUC SLAM Corridor not found under {root}; nothing to do")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = import_tuc_slam(root / "Corridor_Input.txt", root / "Corridor_GT.txt", Path(tmp) / "corridor")
        log = read_matched_log(folder)
        log_ps = read_matched_log(folder, noise="per_sample")
    train, test = log.window(args.train_from, args.split), log.window(args.split, math.inf)
    print(
        f"Corridor: {len(log)} query frames, {len(log.match_frame)} candidates; training frames "
        f"{args.train_from:g} <= t < {args.split:g} s ({len(train)}), held-out t >= {args.split:g} s ({len(test)})"
    )
    t0 = time.perf_counter()
    monitor, report = train_log_monitor(
        [train], target_precision=args.target_precision, min_inlier_share=args.min_inlier_share, seed=args.seed
    )
    print(report)
    print(f"training {time.perf_counter() - t0:.1f} s")
    g = gate_quality(monitor, test)
    print(
        f"held-out gate: precision {g['precision']:.3f}, recall {g['recall']:.3f}, AP {g['ap']:.3f} "
        f"(in-tolerance share {g['share']:.3f})"
    )
    for seed in range(args.seed_spread):
        m_s, r_s = train_log_monitor(
            [train], target_precision=args.target_precision, min_inlier_share=args.min_inlier_share, seed=seed
        )
        gs = gate_quality(m_s, test)
        print(
            f"seed {seed}: {m_s.layout}, threshold {r_s.calibration['threshold']:.3f}; held-out precision "
            f"{gs['precision']:.3f}, recall {gs['recall']:.3f}, AP {gs['ap']:.3f}",
            flush=True,
        )
    first = log.window(-math.inf, args.split)
    m_first, _ = train_log_monitor([first], target_precision=args.target_precision, seed=args.seed)
    g1 = gate_quality(m_first, test)
    print(
        f"trained from t = 0 instead (first loop included): held-out precision {g1['precision']:.3f}, recall "
        f"{g1['recall']:.3f}, AP {g1['ap']:.3f}"
    )

    obs = observe_log(test, {"monitor": monitor})
    header = (
        "| policy | APE RMSE | mean | max | share < 2 m | localized | fix precision / recall | runtime s |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    results: dict[str, dict[str, float]] = {}
    for mode in ("smooth", "causal"):
        names = policies_for(mode)
        if args.quick:
            names = [p for p in names if p in ("ungated", "gated+cauchy", "robust:cauchy", "topo", "oracle")]
        print(f"\n### {mode}\n\n{header}")
        for p in names:
            res = run_policy(obs, p, mode=mode)
            res.gt = obs.gt_xyyaw
            print(row(p, res), flush=True)
            results[f"{mode}/{p}"] = res.metrics
    odo_all, odo_test = odometry_only(log), odometry_only(test)
    print(
        f"\nodometry only, whole sequence: anchored {odo_all['anchored_rmse']:.1f} m, aligned "
        f"{odo_all['aligned_rmse']:.1f} m; held-out part: anchored {odo_test['anchored_rmse']:.1f} m, aligned "
        f"{odo_test['aligned_rmse']:.1f} m"
    )
    obs_ps = observe_log(log_ps.window(args.split, math.inf), {})
    for mode in ("smooth", "causal"):
        m = run_policy(obs_ps, "oracle", mode=mode).metrics
        print(f"oracle, variances read per sample, {mode}: APE RMSE {m['ape_rmse_m']:.2f} m")

    # the must-show targets
    def ape(key: str) -> float:
        return results.get(key, {}).get("ape_rmse_m", math.nan)

    print("\ntargets:")
    print(
        f"  oracle smoothed APE RMSE {ape('smooth/oracle'):.2f} m <= {ORACLE_SMOOTH_APE_M}: "
        f"{ape('smooth/oracle') <= ORACLE_SMOOTH_APE_M}"
    )
    for mode in ("smooth", "causal"):
        aware = {p: ape(f"{mode}/{p}") for p in MONITOR_AWARE if f"{mode}/{p}" in results}
        full = {p: v for p, v in aware.items() if results[f"{mode}/{p}"].get("localized_fraction", 0) > 0}
        best = min(full, key=lambda p: full[p])
        ratio = full[best] / ape(f"{mode}/oracle")
        ok = ratio <= WITHIN_ORACLE and full[best] < ape(f"{mode}/ungated")
        print(
            f"  {mode}: best monitor-aware {best} {full[best]:.2f} m = {ratio:.2f} x oracle "
            f"({ape(f'{mode}/oracle'):.2f}), ungated {ape(f'{mode}/ungated'):.2f}: {ok}"
        )
    gm = results.get("smooth/gated", {})
    ok = gm.get("fix_precision", 0) >= GATE_PRECISION and gm.get("fix_recall", 0) >= GATE_RECALL
    print(
        f"  gate (gated's fix precision / recall in the held-out part) {gm.get('fix_precision', math.nan):.3f} / "
        f"{gm.get('fix_recall', math.nan):.3f} >= {GATE_PRECISION} / {GATE_RECALL}: {ok}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
