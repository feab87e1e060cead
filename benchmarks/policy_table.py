"""Every localization policy, smooth and causal, on the demo's synthetic test sets with its trained monitors.

``python -m benchmarks.policy_table [--demo-out demo_out] [--sets office-adverse,campus-adverse]``

Reads the traverses and monitors that ``vprfuse demo`` wrote (run ``make demo`` first) and prints one markdown table
per set: mean/median/max along-track error (m), unaligned APE RMSE (m), the paper's Experiment-2 precision and
recall, the stricter share of localized frames within tolerance, the localized fraction and the wall time (s).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vprfuse.datasets.synthetic import preset_spec
from vprfuse.datasets.traverse import Traverse
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.core.policies import available_policies
from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, markdown_table, run_policy
from vprfuse.integrity.monitor import load_monitor
from vprfuse.integrity.precision_recall import acceptance_metrics

COLUMNS = (*METRIC_COLUMNS[:-1], "strict_precision", "localized_fraction", "wall_s")
# GTSAM has no incremental GNC, and HoQ / EKF policies carry their own time semantics
CAUSAL_SKIP = ("gnc", "gated+gnc", "hoq", "hoq-reference")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo-out", default="demo_out", help="output folder of 'vprfuse demo'")
    ap.add_argument("--sets", default="office-adverse,campus-adverse", help="comma-separated <preset>-<condition>")
    ap.add_argument("--quick", action="store_true", help="one set, graph policies only")
    args = ap.parse_args(argv)
    root = Path(args.demo_out)
    if not (root / "monitors" / "mlp.npz").exists():
        print(f"{root}: no demo output here; run 'make demo' first (or pass --demo-out)", file=sys.stderr)
        return 2
    monitors = {
        k: load_monitor(root / "monitors" / f"{f}.npz")
        for k, f in (("monitor", "mlp"), ("svm", "svm"), ("np", "np"), ("nr", "nr"))
    }
    sets = args.sets.split(",")[:1] if args.quick else args.sets.split(",")
    policies = [p for p in available_policies() if not (args.quick and p.startswith("ekf-"))]
    for name in sets:
        preset, cond = name.rsplit("-", 1)
        ref = Traverse.load(root / "traverses" / f"{preset}_reference.npz")
        qry = Traverse.load(root / "traverses" / f"{preset}_{cond}_query.npz")
        tol = float(qry.metadata.get("tolerance_m") or preset_spec(preset).tolerance_m)
        obs = observe(ref, qry, monitors, tol)
        rows = {}
        for p in policies:
            rows[p] = run_policy(obs, p, mode="smooth").metrics
            if not p.startswith("ekf-") and p not in CAUSAL_SKIP:
                rows[f"{p} (causal)"] = run_policy(obs, p, mode="causal").metrics
        oracle = obs.verdicts["oracle"]
        m = acceptance_metrics(obs.verdicts["monitor"], oracle)
        print(
            f"\n### {name}: {len(obs)} frames, VPR in tolerance {oracle.mean():.1%}, monitor accepts "
            f"{m['accepted_fraction']:.1%} with precision {m['precision']:.1%} and recall {m['recall']:.1%}\n"
        )
        print(markdown_table(rows, COLUMNS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
