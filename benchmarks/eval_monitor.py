"""The integrity monitor on worlds it was and was not trained on: ranking, PR curve, operating point, calibration.

``python -m benchmarks.eval_monitor [--quick] [--out DIR] [--no-nordland] [--paper] [--seed N]``

Monitors, all from :func:`vprfuse.train_monitor` (HOG descriptors, as the demo):

* ``default``: the demo's monitor, ``auto`` preset on the four demo training pairs (office-train and campus-train,
  normal and adverse), environments office/campus: leave-one-environment-out selection and calibration.
* ``office-only`` / ``campus-only``: trained on one environment's two training pairs (leave-one-pair-out), tested on
  the other environment's test routes (and their own).
* ``nordland``: trained on Nordland places 0-1787 (summer reference, winter query), tested on places 1788-3575.
* ``paper`` (with ``--paper``; minutes): the paper's exact preset on the four demo training pairs.

Per monitor and test set it prints: average precision (AP) of the monitor's probability, of the best-match distance
(the distance-threshold baseline) and the accept-all precision; whether the monitor's PR curve stays above
accept-all (lowest precision over recall 0.05-0.95); the operating point (precision / recall / accepted share of the
accepted matches) at the monitor's own threshold beside the paper's rule (raw network output >= 0.5); expected
calibration error (ECE) of the raw output and of the calibrated probability. Held-out (cross-validated) figures from
training are printed with each monitor. ``--out`` also writes PR curves and reliability diagrams.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

import vprfuse
from vprfuse.datasets.synthetic import make_pair
from vprfuse.errors import VprfuseError
from vprfuse.integrity.calibration import expected_calibration_error
from vprfuse.integrity.precision_recall import acceptance_metrics, average_precision, precision_recall_curve
from vprfuse.integrity.training import label_pair, training_set

DESCRIPTOR = "hog"
TRAIN = ("office-train", "campus-train")
TEST = ("office", "campus")
CONDITIONS = ("normal", "adverse")


def demo_pairs(presets: tuple[str, ...], seed: int, length_m: float | None) -> dict[str, tuple[Any, Any, float]]:
    """``{"<preset>-<condition>": (reference, query, tolerance_m)}`` of the demo's synthetic worlds."""
    out = {}
    for preset in presets:
        for cond in CONDITIONS:
            p = make_pair(preset, cond, seed=seed, length_m=length_m, descriptor=DESCRIPTOR)
            out[f"{preset}-{cond}"] = (p.reference, p.query, p.tolerance_m)
    return out


def nordland_pairs(n_places: int) -> dict[str, tuple[Any, Any, float]]:
    """Nordland summer/winter, HOG: training places [0, n), test places [1788, 1788 + n) (the measurements' split)."""
    from vprfuse.datasets.descriptors import get_descriptor
    from vprfuse.datasets.public import load_nordland_pair

    desc = get_descriptor(DESCRIPTOR)
    out = {}
    for name, start, seed in (("nordland-train", 0, 1), ("nordland", 1788, 2)):
        p = load_nordland_pair(n_places=n_places, start=start, seed=seed)
        for tr in (p.reference, p.query):
            tr.descriptors = desc.compute(tr.images)
            tr.metadata["descriptor"] = DESCRIPTOR
        out[name] = (p.reference, p.query, p.tolerance_m)
    return out


def score_set(monitor: Any, pair: tuple[Any, Any, float]) -> dict[str, Any]:
    """Every figure of one monitor on one test pair."""
    ref, qry, tol = pair
    lm = label_pair(ref, qry, tol, layouts=(monitor.layout, "distance"))
    y = lm.labels
    X = lm.matches.features[monitor.layout]
    prob = monitor.predict_proba(X)
    raw = monitor.raw_proba(X) if hasattr(monitor, "raw_proba") else prob
    curve = precision_recall_curve(prob, y)
    # the curve ends at accept-all (recall 1, precision = the in-tolerance share): compare the points before it
    low = (curve.recall >= 0.05) & (curve.recall <= 0.95)
    base = float(y.mean())
    op = acceptance_metrics(monitor.predict(X), y)
    paper = acceptance_metrics(raw >= 0.5, y)
    return {
        "n": int(y.size),
        "in_tol": base,
        "ap": average_precision(prob, y),
        "ap_distance": average_precision(-lm.matches.match_distance, y),
        "min_precision": float(np.nanmin(curve.precision[low])) if low.any() else math.nan,
        "op": op,
        "paper": paper,
        "ece_raw": expected_calibration_error(raw, y),
        "ece_cal": expected_calibration_error(prob, y),
        "prob": prob,
        "raw": raw,
        "labels": y,
    }


def _f(x: float, nd: int = 3) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def print_tables(name: str, monitor: Any, report: Any, rows: dict[str, dict[str, Any]]) -> None:
    cal = report.calibration
    print(f"\n## {name}: chosen {report.chosen}, threshold {monitor.threshold:.3f}\n")
    print("```\n" + str(report) + "\n```\n")
    print("| test set | frames | in tol | AP monitor | AP distance | PR above accept-all (min P at R 0.05-0.95) |")
    print("|---|---|---|---|---|---|")
    for s, r in rows.items():
        above = "yes" if r["min_precision"] >= r["in_tol"] else "NO"
        print(
            f"| {s} | {r['n']} | {_f(r['in_tol'])} | {_f(r['ap'])} | {_f(r['ap_distance'])} | "
            f"{above} ({_f(r['min_precision'])}) |"
        )
    print(
        f"\nOperating point (target precision {cal.get('target_precision', 0.5):g}, threshold "
        f"{monitor.threshold:.3f}) beside the paper's rule (raw output >= 0.5); precision / recall / accepted share:\n"
    )
    print("| test set | default P | default R | default accepted | paper-0.5 P | paper-0.5 R | paper-0.5 accepted |")
    print("|---|---|---|---|---|---|---|")
    for s, r in rows.items():
        o, p = r["op"], r["paper"]
        print(
            f"| {s} | {_f(o['precision'])} | {_f(o['recall'])} | {_f(o['accepted_fraction'])} | "
            f"{_f(p['precision'])} | {_f(p['recall'])} | {_f(p['accepted_fraction'])} |"
        )
    print("\nCalibration error (ECE, 10 bins): raw output vs calibrated probability\n")
    print("| data | ECE raw | ECE calibrated |")
    print("|---|---|---|")
    if cal:
        print(f"| held-out training folds (cross-fitted) | {_f(cal['ece_before'])} | {_f(cal['ece_after'])} |")
    for s, r in rows.items():
        print(f"| {s} | {_f(r['ece_raw'])} | {_f(r['ece_cal'])} |")


def write_figures(out: Path, name: str, rows: dict[str, dict[str, Any]]) -> None:
    from vprfuse.fusion.app import plots

    out.mkdir(parents=True, exist_ok=True)
    for s, r in rows.items():
        plots.plot_precision_recall(out / f"{name}_{s}_pr.png", r["prob"], r["labels"], title=f"{name} on {s}")
    plots.plot_reliability(
        out / f"{name}_reliability.png",
        {f"{s} raw": (r["raw"], r["labels"]) for s, r in rows.items()}
        | {f"{s} calibrated": (r["prob"], r["labels"]) for s, r in rows.items()},
        title=f"{name}: reliability on its test sets",
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="60 m routes, 300 Nordland places, 2 epochs (a smoke run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-nordland", action="store_true")
    ap.add_argument("--paper", action="store_true", help="also the paper preset on the demo's training pairs")
    ap.add_argument("--out", type=Path, help="folder for PR curves and reliability diagrams")
    args = ap.parse_args(argv)
    length = 60.0 if args.quick else None
    kw = {"epochs": 2, "alpha": 1.0} if args.quick else {}
    train = demo_pairs(TRAIN, args.seed, length)
    test = demo_pairs(TEST, args.seed, length)
    env = {k: k.split("-", 1)[0] for k in train}
    print(f"# Integrity monitor evaluation (HOG, seed {args.seed}{', quick' if args.quick else ''})")

    def run(name: str, train_keys: list[str], test_sets: dict[str, Any], **extra: Any) -> None:
        ts = training_set([train[k] for k in train_keys], [env[k] for k in train_keys])
        monitor, report = vprfuse.train_monitor(ts, seed=args.seed, progress=False, **{**kw, **extra})
        rows = {s: score_set(monitor, p) for s, p in test_sets.items()}
        print_tables(name, monitor, report, rows)
        if args.out:
            write_figures(args.out, name, rows)

    nord: dict[str, Any] = {}
    if not args.no_nordland:
        try:
            nord = nordland_pairs(300 if args.quick else 1788)
        except VprfuseError as exc:
            print(f"\nNordland skipped: {exc}")
    unseen = {"nordland": nord["nordland"]} if nord else {}
    run("default", list(train), test | unseen)
    office = {k: v for k, v in test.items() if k.startswith("office")}
    campus = {k: v for k, v in test.items() if k.startswith("campus")}
    run("office-only", [k for k in train if k.startswith("office")], campus | office)
    run("campus-only", [k for k in train if k.startswith("campus")], office | campus)
    if args.paper:
        run("paper", list(train), test, preset="paper")
    if nord:
        ts = training_set([nord["nordland-train"]])
        monitor, report = vprfuse.train_monitor(ts, seed=args.seed, progress=False, **kw)
        rows = {"nordland": score_set(monitor, nord["nordland"])}
        print_tables("nordland", monitor, report, rows)
        if args.out:
            write_figures(args.out, "nordland", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
