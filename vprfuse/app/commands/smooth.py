"""``vprfuse smooth``: a query localized against a reference (or a matched log) with one policy."""

from __future__ import annotations

import argparse
import sys

from vprfuse.app.commands import common

#: ``vprfuse smooth`` warns when more than this share of a least-squares policy's fixes reject their model.
FIX_MODEL_WARNING_SHARE = 0.1


def cmd_smooth(args: argparse.Namespace) -> int:
    """Localize with ``--policy`` and write its outputs to ``--out``; 0, or 3 where nothing could be scored."""
    from vprfuse.app.outputs import write_smooth
    from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, run_policy

    common.check_pair_or_log(args)
    common.check_out_dir(args)
    common.check_out_bag(args)
    common.check_policies([args.policy], args.mode, args, "--policy")
    from vprfuse.app.policy_choice import check_monitor_given

    check_monitor_given([args.policy], args.monitor is not None, "--policy")
    obs = common.observations(args)
    config = common.localizer_config(args)
    result = run_policy(obs, args.policy, mode=args.mode, config=config, all_frames=args.score_all_frames)
    write_smooth(args.out, obs, result, force=args.force, localizer=config)
    common.write_out_bag(args, obs, {args.policy: result.estimate})
    print(f"{args.policy} ({result.estimate.mode or args.mode}):")
    for k in METRIC_COLUMNS:
        if k in result.metrics:
            print(f"  {k:22s} {result.metrics[k]:.3f}")
    print(f"wrote {args.out}/trajectory.tum, ground_truth.tum, frames.csv, metrics.json, figures/")
    _warn_fix_model(args.policy, result.estimate)
    return common.report_unscored(args, {args.policy: result.not_scored})


def _warn_fix_model(policy: str, est) -> None:
    """One warning line where a least-squares policy's fixes reject its Gaussian model (its answer may be far off)."""
    from vprfuse.fusion.core.policies import get_policy

    share = est.info.get("fixes_outside_bound")
    if get_policy(policy).gaussian_fixes and share is not None and share > FIX_MODEL_WARNING_SHARE:
        print(
            f"vprfuse: warning: {policy}: {share:.0%} of its fixes lie outside their noise's 99 % region at the "
            "estimate (about 1 % where its Gaussian model fits); the answer may be far off: a robust or topometric "
            "policy copes with wrong fixes",
            file=sys.stderr,
        )
