"""Is the hard world hard on every seed? The corridor world's key policies over several seeds, one monitor.

``python -m benchmarks.hard_world_seeds [--seeds 0,1,2,3,4,5] [--monitor mlp.npz] [--condition adverse]``

One monitor (trained as in :mod:`benchmarks.stress_matrix`, on the seed-0 training worlds, or the file given with
``--monitor``) is applied to the ``corridor`` test world of each seed: for seeds other than 0 it is a world the
monitor never saw and the preset was not designed on. Prints, per seed, the inlier share, the monitor's acceptance
and precision, and the mean / max along-track error (m) of the monitor-free, monitor-aware and oracle policies in
smooth and causal mode, then how many seeds each policy failed on (mean error above ``--fail-m``).
"""

from __future__ import annotations

import argparse
import sys

from benchmarks.stress_matrix import synthetic_row, train_monitor
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.evaluation.compare import markdown_table, run_policy
from vprfuse.integrity.monitor import load_monitor

POLICIES = ("ungated", "robust:cauchy", "robust:dcs", "gnc", "gated", "soft", "gated+cauchy", "oracle")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0,1,2,3,4,5")
    ap.add_argument("--condition", default="adverse", choices=("normal", "adverse"))
    ap.add_argument("--monitor", help="monitor file (default: train one on the seed-0 training worlds)")
    ap.add_argument("--fail-m", type=float, default=1.0, help="mean along-track error counted as a failure, m")
    ap.add_argument("--quick", action="store_true", help="smoke run: two seeds, 40 m routes, a 5-epoch monitor")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    length_m, epochs = (40.0, 5) if args.quick else (None, None)
    if args.quick:
        seeds = seeds[:2]
    monitor = load_monitor(args.monitor) if args.monitor else train_monitor(0, epochs, length_m)
    table: dict[str, dict[str, float | str]] = {}
    failures: dict[str, dict[str, int]] = {}
    for seed in seeds:
        col = f"seed {seed}"
        ref, qry, tol = synthetic_row("corridor", args.condition, length_m)(seed)
        obs = observe(ref, qry, {"monitor": monitor}, tol)
        ok, acc = obs.verdicts["oracle"], obs.verdicts["monitor"]
        table.setdefault("in tolerance", {})[col] = float(ok.mean())
        table.setdefault("monitor accepts", {})[col] = float(acc.mean())
        table.setdefault("monitor precision", {})[col] = float(ok[acc].mean()) if acc.any() else float("nan")
        for mode in ("smooth", "causal"):
            for p in POLICIES:
                if p == "gnc" and mode == "causal":
                    continue
                m = run_policy(obs, p, mode=mode).metrics
                mean, worst = m["along_track_mean_m"], m["along_track_max_m"]
                key = f"{p} ({mode})"
                table.setdefault(key, {})[col] = f"{mean:.2f} / {worst:.1f}"
                failed = failures.setdefault(key, {"failed": 0})
                failed["failed"] += int(not mean <= args.fail_m)
        print(f"seed {seed} done", flush=True)
    cols = [f"seed {s}" for s in seeds]
    print(f"\n### corridor-{args.condition}: mean / max along-track error (m) per seed\n")
    print(markdown_table(table, cols, key="", digits=3))
    print(f"\nseeds with mean error above {args.fail_m:g} m (of {len(seeds)}):\n")
    print(markdown_table(failures, ("failed",), key="policy (mode)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
