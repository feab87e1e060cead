"""Does the default monitor's operating point transfer? Monitors trained on demo worlds, judged on a look they never
saw (the warehouse) and on the demo's own test routes.

``python -m benchmarks.monitor_transfer [--quick] [--no-fusion] [--json FILE]``

Monitors (HOG, tolerance 0.5 m, ``vprfuse.train_monitor``): ``default`` (auto preset, self-calibrating) and
``paper`` (the paper's preset, threshold 0.5) on the same training data, which is one of

* ``office-train/normal``, ``campus-train/normal``, ``office-train/adverse``, ``corridor-train/adverse`` (one route);
* ``demo``: the demo's four training pairs (office-train and campus-train, normal and adverse, by environment).

Per monitor and test route: AP of the monitor's probability, of the best-match distance and accept-all; precision /
recall of the accepted matches at the trained threshold alone (the rule before self-calibration), self-calibrated over
the whole log (what ``smooth`` uses), self-calibrated causally (``causal`` mode), and for the paper's preset; the
accepted share. With fusion (the warehouse routes, ``one route`` office-train/normal and ``demo``): mean along-track
error (m) and localized share of ``gated``, ``soft``, ``gated+cauchy``, ``gated:plain`` (the gate without its
chi-square test), ``topo+graph``, ``robust:cauchy`` and ``oracle`` (smooth and causal), and whether each monitor
policy is within 1.5x the oracle's + 0.2 m on >= 90 % of frames. The baselines in the same run: the trained
threshold without self-calibration, the paper's preset, and ``gated:plain``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from vprfuse.datasets.synthetic import make_pair
from vprfuse.fusion.evaluation.compare import compare_pair
from vprfuse.integrity.precision_recall import average_precision
from vprfuse.integrity.training import label_pair, train_monitor

TOL = 0.5
ONE_ROUTE = (("office-train", "normal", 0), ("campus-train", "normal", 0), ("office-train", "adverse", 5))
ONE_ROUTE += (("corridor-train", "adverse", 0),)
HELD_OUT = tuple(("warehouse", c, s) for s in (1, 2, 3) for c in ("normal", "adverse"))
DEMO_TEST = tuple((p, c, 1) for p in ("office", "campus", "corridor") for c in ("normal", "adverse"))
FUSION_POLICIES = ("gated", "soft", "gated+cauchy", "gated:plain", "topo+graph", "robust:cauchy", "oracle")
FUSION_MODES = ("smooth", "causal")
FUSION_MONITORS = ("office-train/normal", "demo")


def _pair(preset: str, condition: str, seed: int, length_m: float | None) -> Any:
    return make_pair(preset, condition, seed=seed, descriptor="hog", length_m=length_m)


def _pr(accepted: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
    tp = float(np.sum(accepted & labels))
    return tp / max(float(accepted.sum()), 1.0), tp / max(float(labels.sum()), 1.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="40 m routes, one training route, two test routes")
    ap.add_argument("--no-fusion", action="store_true", help="gate figures only")
    ap.add_argument("--json", help="also write every figure to this JSON file")
    args = ap.parse_args(argv)
    length = 40.0 if args.quick else None
    one_route = ONE_ROUTE[:1] if args.quick else ONE_ROUTE
    tests = (HELD_OUT[:2] if args.quick else HELD_OUT) + (() if args.quick else DEMO_TEST)
    trainings: dict[str, list[tuple[Any, Any, float]]] = {}
    envs: dict[str, list[str] | None] = {}
    for p, c, s in one_route:
        pr = _pair(p, c, s, length)
        trainings[f"{p}/{c}"], envs[f"{p}/{c}"] = [(pr.reference, pr.query, TOL)], None
    if not args.quick:
        demo = [("office-train", c) for c in ("normal", "adverse")] + [
            ("campus-train", c) for c in ("normal", "adverse")
        ]
        trainings["demo"] = [(q.reference, q.query, TOL) for q in (_pair(p, c, 0, None) for p, c in demo)]
        envs["demo"] = [p.split("-")[0] for p, _ in demo]
    monitors = {}
    for name, pairs in trainings.items():
        t0 = time.perf_counter()
        auto, _ = train_monitor(pairs, environments=envs[name], progress=False)
        paper, _ = train_monitor(pairs, environments=envs[name], preset="paper", progress=False)
        monitors[name] = (auto, paper)
        took = time.perf_counter() - t0
        print(f"trained {name}: default layout {auto.layout}, threshold {auto.threshold:.3f} ({took:.0f} s)")
    rows: list[dict[str, Any]] = []
    test_pairs = {f"{p}/{c}/{s}": _pair(p, c, s, length) for p, c, s in tests}
    for mname, (auto, paper) in monitors.items():
        for tname, pair in test_pairs.items():
            lm = label_pair(pair.reference, pair.query, TOL, tuple({auto.layout, paper.layout, "distance"}))
            y = lm.labels.astype(bool)
            X = lm.matches.features[auto.layout]
            prob = auto.predict_proba(X)
            row: dict[str, Any] = {"monitor": mname, "route": tname, "held_out_look": tname.startswith("warehouse")}
            row["in_tolerance"] = float(y.mean())
            row["ap"] = average_precision(prob, y)
            row["ap_distance"] = average_precision(-lm.matches.match_distance, y)
            row["trained"] = _pr(prob >= auto.threshold, y)
            whole = auto.accept_log(X)
            row["self"] = _pr(whole, y)
            row["causal"] = _pr(auto.accept_log(X, causal=True), y)
            row["paper"] = _pr(paper.predict(lm.matches.features[paper.layout]), y)
            row["accepted_share"] = float(whole.mean())
            if not args.no_fusion and mname in FUSION_MONITORS and row["held_out_look"]:
                comps = compare_pair(
                    pair.reference, pair.query, {"monitor": auto}, TOL, policies=FUSION_POLICIES, modes=FUSION_MODES
                )
                row["fusion"], row["fusion_ok"] = {}, {}
                for mode, comp in comps.items():
                    res = comp.results
                    oracle = res["oracle"].metrics["along_track_mean_m"]
                    row["fusion"][mode] = {
                        p: (r.metrics["along_track_mean_m"], r.metrics["localized_fraction"]) for p, r in res.items()
                    }
                    row["fusion_ok"][mode] = {
                        p: bool(
                            res[p].metrics["localized_fraction"] >= 0.9
                            and res[p].metrics["along_track_mean_m"] <= 1.5 * oracle + 0.2
                        )
                        for p in ("gated", "soft", "gated+cauchy", "gated:plain")
                    }
            rows.append(row)
            print(f"  {mname} on {tname}: done", file=sys.stderr, flush=True)
    _print_tables(rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


def _f(pr: tuple[float, float]) -> str:
    mark = "" if pr[0] >= 0.9 and pr[1] >= 0.3 else " ✗"
    return f"{pr[0]:.2f} / {pr[1]:.2f}{mark}"


def _print_tables(rows: list[dict[str, Any]]) -> None:
    print("\n## Gate: precision / recall of the accepted matches (✗: below precision 0.9 or recall 0.3)\n")
    print(
        "| monitor | route | in tol. | AP monitor / distance / all | trained threshold | self-calibrated | causal "
        "| paper preset | accepted |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['monitor']} | {r['route']} | {r['in_tolerance']:.2f} | {r['ap']:.3f} / {r['ap_distance']:.3f} / "
            f"{r['in_tolerance']:.3f} | {_f(r['trained'])} | {_f(r['self'])} | {_f(r['causal'])} | "
            f"{_f(r['paper'])} | {r['accepted_share']:.1%} |"
        )
    for key in ("trained", "self", "causal", "paper"):
        for held in (True, False):
            sel = [r for r in rows if r["held_out_look"] == held]
            if sel:
                ok = sum(r[key][0] >= 0.9 and r[key][1] >= 0.3 for r in sel)
                where = "held-out look" if held else "demo test routes"
                print(f"{key}: target met on {ok} of {len(sel)} ({where})")
    fused = [r for r in rows if "fusion" in r]
    if not fused:
        return
    for mode in FUSION_MODES:
        print(
            f"\n## Fusion ({mode}): mean along-track error m (localized share); ✗: not within 1.5x oracle + 0.2 m on "
            ">= 90 % of frames\n"
        )
        print("| monitor | route | " + " | ".join(FUSION_POLICIES) + " |")
        print("|---|---|" + "---|" * len(FUSION_POLICIES))
        for r in fused:
            cells = []
            for p in FUSION_POLICIES:
                e, loc = r["fusion"][mode][p]
                bad = " ✗" if p in r["fusion_ok"][mode] and not r["fusion_ok"][mode][p] else ""
                cells.append(f"{e:.3f} ({loc:.0%}){bad}")
            print(f"| {r['monitor']} | {r['route']} | " + " | ".join(cells) + " |")
        for p in ("gated", "soft", "gated+cauchy", "gated:plain"):
            for mname in FUSION_MONITORS:
                sel = [r for r in fused if r["monitor"] == mname]
                if sel:
                    ok = sum(r["fusion_ok"][mode][p] for r in sel)
                    print(f"{mode} {p} ({mname} monitor): within bounds on {ok} of {len(sel)}")


if __name__ == "__main__":
    sys.exit(main())
