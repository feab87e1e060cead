"""The integrity monitor on worlds it was and was not trained on: ranking, PR curve, operating point, calibration.

``python -m benchmarks.eval_monitor [--quick] [--out DIR] [--no-nordland] [--paper] [--novelty] [--seed N]
[--calibration isotonic] [--min-inlier-share S]``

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
    accepted = monitor.predict(X)
    op = acceptance_metrics(accepted, y)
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
        "accepted": accepted,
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
        mp = r["min_precision"]
        above = "n/a (no curve point there)" if not math.isfinite(mp) else "yes" if mp >= r["in_tol"] else "NO"
        print(
            f"| {s} | {r['n']} | {_f(r['in_tol'])} | {_f(r['ap'])} | {_f(r['ap_distance'])} | "
            f"{above} ({_f(r['min_precision'])}) |"
        )
    rule = (
        f"target precision {cal['target_precision']:g} down to in-tolerance share {cal['min_inlier_share']:g}"
        if cal
        else "the paper's rule"
    )
    print(
        f"\nOperating point ({rule}, threshold {monitor.threshold:.3f}) beside the paper's rule (raw output >= 0.5); "
        "precision / recall / accepted share:\n"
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
    """PR curve per test set; one reliability diagram (raw vs calibrated) over the synthetic sets and Nordland."""
    from vprfuse.app import plots

    out.mkdir(parents=True, exist_ok=True)
    for s, r in rows.items():
        plots.plot_precision_recall(
            out / f"{name}_{s}_pr.png", r["prob"], r["labels"], accepted=r["accepted"], title=f"{name} on {s}"
        )
    groups = {"synthetic test sets": [r for s, r in rows.items() if s != "nordland"]}
    groups["nordland"] = [rows["nordland"]] if "nordland" in rows else []
    curves = {}
    for label, group in groups.items():
        if group:
            y = np.concatenate([r["labels"] for r in group])
            curves[f"{label}, raw"] = (np.concatenate([r["raw"] for r in group]), y)
            curves[f"{label}, calibrated"] = (np.concatenate([r["prob"] for r in group]), y)
    plots.plot_reliability(out / f"{name}_reliability.png", curves, title=f"{name}: reliability on unseen routes")


def novelty_weight(train_X: np.ndarray):
    """A shift guard that was measured and not adopted (docs/monitor.md): ``w = exp(-max(0, m2 / q99 - 1))``.

    ``m2`` is the squared Mahalanobis distance of a standardised row to the training rows (Ledoit-Wolf covariance),
    ``q99`` its 99th percentile on the training rows; the monitor's probability would be multiplied by ``w``.
    """
    from sklearn.covariance import LedoitWolf

    mu, sd = train_X.mean(0), train_X.std(0)
    sd[sd < 1e-12] = 1.0
    lw = LedoitWolf().fit((train_X - mu) / sd)

    def m2(X: np.ndarray) -> np.ndarray:
        z = (X - mu) / sd - lw.location_
        return np.einsum("ij,jk,ik->i", z, lw.precision_, z)

    q99 = np.quantile(m2(train_X), 0.99)
    return lambda X: np.exp(-np.maximum(0.0, m2(X) / q99 - 1.0))


def novelty_table(ts: Any, test_sets: dict[str, Any], seed: int, kw: dict[str, Any]) -> None:
    """Operating point and ECE with and without the novelty shrink, for the odo and 48+odo layouts."""
    print("\n## Shift guard (measured, not adopted): probability x novelty weight, same threshold\n")
    print("| layout | test set | mean weight | P / R / ECE plain | P / R / ECE with the weight |")
    print("|---|---|---|---|---|")
    for layout in ("odo", "48+odo"):
        monitor, _ = vprfuse.train_monitor(ts, layout=layout, seed=seed, progress=False, **kw)
        weight = novelty_weight(ts.features(layout))
        for name, pair in test_sets.items():
            lm = label_pair(*pair, layouts=(layout,))
            X, y = lm.matches.features[layout], lm.labels
            p, w = monitor.predict_proba(X), weight(X)
            cells = []
            for q in (p, p * w):
                m = acceptance_metrics(q >= monitor.threshold, y)
                cells.append(f"{_f(m['precision'])} / {_f(m['recall'])} / {_f(expected_calibration_error(q, y))}")
            print(f"| {layout} | {name} | {_f(float(w.mean()), 2)} | {cells[0]} | {cells[1]} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="60 m routes, 300 Nordland places, 2 epochs (a smoke run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-nordland", action="store_true")
    ap.add_argument("--paper", action="store_true", help="also the paper preset on the demo's training pairs")
    ap.add_argument("--novelty", action="store_true", help="also measure the shift guard that was not adopted")
    ap.add_argument("--calibration", choices=("platt", "isotonic"), default="platt", help="the auto monitors' map")
    ap.add_argument(
        "--min-inlier-share", type=float, help="the auto monitors' operating-point share (1 = no reweighting)"
    )
    ap.add_argument("--out", type=Path, help="folder for PR curves and reliability diagrams")
    args = ap.parse_args(argv)
    length = 60.0 if args.quick else None
    kw: dict[str, Any] = {"epochs": 2, "alpha": 1.0} if args.quick else {}
    kw |= {"calibration": args.calibration, "min_inlier_share": args.min_inlier_share}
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
    if args.novelty:
        ts_all = training_set(list(train.values()), [env[k] for k in train])
        novelty_table(ts_all, test | unseen, args.seed, kw)
    office = {k: v for k, v in test.items() if k.startswith("office")}
    campus = {k: v for k, v in test.items() if k.startswith("campus")}
    run("office-only", [k for k in train if k.startswith("office")], campus | office)
    run("campus-only", [k for k in train if k.startswith("campus")], office | campus)
    if args.paper:
        run("paper", list(train), test | unseen, preset="paper", calibration="platt", min_inlier_share=None)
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
