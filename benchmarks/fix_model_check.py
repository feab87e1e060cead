"""What the fix-model check says on the stress worlds: ``python -m benchmarks.fix_model_check``.

``python -m benchmarks.fix_model_check [--monitor mlp.npz] [--seed 2] [--rows a,b]``

For each graph policy, causal and smoothed, at the worlds' own 10 Hz and odometry: ``info["fixes_outside_bound"]``
(the share of its fixes outside the 99 % region of their noise at the estimate,
:func:`vprfuse.fusion.core.problem.fixes_outside_bound`) beside the along-track mean error it is meant to warn of.
The default seed, 2, is one the check was not written on.
"""

from __future__ import annotations

import argparse
import logging
import math

from benchmarks.stress_matrix import (
    add_world_arguments,
    policy_rows,
    print_table_header,
    world_arguments,
    world_observations,
)
from vprfuse.fusion.evaluation.compare import PolicyResult

POLICIES = ("ungated", "gated", "soft", "robust:cauchy", "gated+cauchy", "gnc", "oracle", "topo+graph")
DEFAULT_ROWS = ("campus-adverse", "corridor-normal", "corridor-adverse")


def _cell(result: PolicyResult) -> str:
    share = result.estimate.info.get("fixes_outside_bound", math.nan)
    err = result.metrics.get("along_track_mean_m", math.nan)
    return "not localized" if not math.isfinite(err) else f"{share:.1%} / {err:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_world_arguments(ap, DEFAULT_ROWS, seed=2)
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)
    rows, monitor = world_arguments(ap, args)
    print("Fixes outside their 99 % region / along-track mean error (m)\n")
    print_table_header(POLICIES)
    for name in rows:
        policy_rows(f"{name} (seed {args.seed})", world_observations(name, args.seed, monitor), POLICIES, _cell)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
