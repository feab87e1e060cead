"""``vprfuse compare``: several policies on the same data; table, CSV, JSON, figures and optionally a bag."""

from __future__ import annotations

import argparse

from vprfuse.app.commands import common


def cmd_compare(args: argparse.Namespace) -> int:
    """Run ``--policies`` on one pair or log and write the comparison to ``--out``; 0, or 3 where none was scored."""
    from vprfuse.app import policy_choice
    from vprfuse.app.outputs import write_comparison
    from vprfuse.fusion.evaluation.compare import compare_pair

    if args.policies:
        policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    else:  # the default set, less what cannot run in this mode or without a monitor
        policies, note = policy_choice.default_policies(args.mode, args.monitor is not None)
        common.note(note)
    common.check_pair_or_log(args)
    common.check_out_dir(args)
    common.check_out_bag(args)
    common.check_policies(policies, args.mode, args, "--policies")
    policy_choice.check_monitor_given(policies, args.monitor is not None, "--policies")
    if args.matches is not None:
        return _compare_log(args, policies)
    ref, qry = common.load_pair(args.reference, args.query, args)
    policies, note = policy_choice.adapt_to_query(policies, qry.gt_xyyaw is not None, bool(args.policies), args.query)
    common.note(note)
    tolerance = common.tolerance(args, qry, ref)
    allow = args.allow_unrecorded_monitor
    config = common.localizer_config(args)
    comp = compare_pair(
        ref,
        qry,
        common.monitors(args),
        tolerance,
        policies,
        modes=(args.mode,),
        progress=True,
        allow_unrecorded=allow,
        standardise=args.standardise_candidates,
        config=config,
        all_frames=args.score_all_frames,
    )[args.mode]
    extra = {"policies": policies, "mode": args.mode, "odometry_bias": config.graph.odometry_bias}
    extra["score_all_frames"] = args.score_all_frames
    write_comparison(args.out, comp, force=args.force, extra=extra, localizer=config)
    common.warn_gates(comp.obs)
    common.write_out_bag(args, comp.obs, {p: r.estimate for p, r in comp.results.items()})
    print(comp.markdown())
    print(f"\nwrote {args.out}/metrics.json, comparison.csv, frames.csv, ground_truth.tum, trajectories/, figures/")
    return common.report_unscored(args, {p: r.not_scored for p, r in comp.results.items()})


def _compare_log(args: argparse.Namespace, policies: list[str]) -> int:
    """``vprfuse compare --matches DIR``: the same comparison on a matched log's observations."""
    from vprfuse.app import policy_choice
    from vprfuse.app.outputs import write_comparison
    from vprfuse.fusion.evaluation.compare import compare

    obs = common.observations(args)
    policies, note = policy_choice.adapt_to_query(policies, obs.gt_xyyaw is not None, bool(args.policies), args.matches)
    common.note(note)
    config = common.localizer_config(args)
    comp = compare(obs, policies, mode=args.mode, config=config, progress=True, all_frames=args.score_all_frames)
    extra = {"policies": policies, "mode": args.mode, "odometry_bias": config.graph.odometry_bias}
    extra |= {"score_all_frames": args.score_all_frames, "matched_log": args.matches, "window": args.window}
    write_comparison(args.out, comp, force=args.force, extra=extra, localizer=config)
    common.write_out_bag(args, comp.obs, {p: r.estimate for p, r in comp.results.items()})
    print(comp.markdown())
    print(f"\nwrote {args.out}/metrics.json, comparison.csv, frames.csv, ground_truth.tum, trajectories/, figures/")
    return common.report_unscored(args, {p: r.not_scored for p, r in comp.results.items()})
