"""Evaluate the integrity monitors on VPR-Bench SPEDTest (all 10 techniques): ``python -m benchmarks.eval_spedtest``.

Prints a markdown table (precision / recall / accuracy of the accepted matches on the held-out queries, per method,
beside the accept-everything baseline); ``--out DIR`` also writes ``spedtest_eval.csv`` and ``spedtest_eval.json``.
Needs ``../shared/data/vprbench/spedtest`` (or ``$VPRFUSE_SHARED_DATA``).
"""

from __future__ import annotations

import argparse
import sys
import time

from vprfuse.errors import VprfuseError
from vprfuse.integrity.evaluation import SPEDTEST_MLP, evaluate_spedtest, format_markdown, write_results

NOTE = (
    "Distances: each technique's SPEDTest similarity matrix mapped affinely onto [0, 1] by "
    "vprfuse.datasets.public.load_spedtest, d = (s_max - s) / (s_max - s_min) over the whole matrix. Values in %: "
    "P = precision of accepted best matches, R = share of correct best matches accepted, Acc = accuracy of the "
    "accept/reject verdict; baseline accepts all (R = 100). MLP on the 48 distance-vector features, SVM on "
    "[grad, va], N_P/N_R distance thresholds (d <= N) calibrated to the MLP's in-sample precision/recall "
    "(docs/paper.md §5)."
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--techniques", nargs="*", default=None, help="subset of techniques (default: all)")
    ap.add_argument("--train-fraction", type=float, default=0.5, help="share of queries used for training")
    ap.add_argument("--seed", type=int, default=0, help="seed of the query split and of the MLP")
    ap.add_argument("--epochs", type=int, default=SPEDTEST_MLP["epochs"], help="MLP epochs")
    ap.add_argument("--lr", type=float, default=SPEDTEST_MLP["lr"], help="MLP Adam learning rate")
    ap.add_argument("--alpha", type=float, default=SPEDTEST_MLP["alpha"], help="MLP loss weight of wrong matches")
    ap.add_argument("--out", default=None, help="folder for spedtest_eval.csv / .json")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    mlp = {"epochs": args.epochs, "lr": args.lr, "alpha": args.alpha}
    settings = {"train_fraction": args.train_fraction, "seed": args.seed, "mlp": {**SPEDTEST_MLP, **mlp}}
    try:
        t0 = time.perf_counter()
        rows = evaluate_spedtest(args.techniques, args.train_fraction, args.seed, mlp, progress=not args.quiet)
        elapsed = time.perf_counter() - t0
    except VprfuseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_markdown(rows))
    print()
    print(NOTE)
    print(f"Split {args.train_fraction:.0%} train (seed {args.seed}); MLP {settings['mlp']}; {elapsed:.1f} s.")
    if args.out:
        settings["elapsed_s"] = elapsed
        for path in write_results(rows, args.out, settings):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
