"""``vprfuse train``: an integrity monitor trained on (reference, query) pairs or on matched logs."""

from __future__ import annotations

import argparse
from pathlib import Path

from vprfuse.app.commands import common
from vprfuse.errors import ConfigError


def cmd_train(args: argparse.Namespace) -> int:
    """Train a monitor on ``--pair`` or ``--matches`` inputs and write it to ``--out``; exit code 0."""
    from vprfuse.integrity.training import layouts_read, train_monitor, training_set

    out = common.check_out_file(args, "monitor")
    if args.matches:
        return _train_on_logs(args, out)
    if not args.pair:
        raise ConfigError("give --pair REF QRY (repeatable) or --matches DIR (a matched log, repeatable)")
    for flag, value in (("--odometry-noise", args.odometry_noise), ("--window", args.window)):
        if value is not None:
            raise ConfigError(f"{flag} applies to matched logs (--matches DIR)")
    tols, envs = args.tolerance or [], args.env or []
    if tols and len(tols) not in (1, len(args.pair)):
        raise ConfigError(f"--tolerance: give one value, or one per --pair ({len(args.pair)}), got {len(tols)}")
    if envs and len(envs) != len(args.pair):
        raise ConfigError(f"--env: give one environment per --pair ({len(args.pair)}), got {len(envs)}")
    auto_only = (args.target_precision, args.min_inlier_share, args.no_self_calibration or None)
    if args.kind != "mlp" and (args.preset != "auto" or any(v is not None for v in auto_only)):
        raise ConfigError(
            f"--preset, --target-precision, --min-inlier-share and --no-self-calibration apply to --kind mlp, "
            f"not {args.kind}"
        )
    if args.preset == "paper" and args.no_self_calibration:
        raise ConfigError("--no-self-calibration: the paper preset never self-calibrates; drop the flag")
    layouts, alphas, epochs = args.layout, args.alpha, args.epochs
    needed = layouts_read(args.kind, args.preset, layouts, None)  # an unknown layout is refused before any loading
    pairs = []
    for i, (ref, qry) in enumerate(args.pair):
        r, q = common.load_pair(ref, qry, args)
        tol = tols[i if len(tols) > 1 else 0] if tols else q.metadata.get("tolerance_m")
        if not tol:
            raise ConfigError(f"--tolerance is required for pair {ref} {qry} (the traverses do not record one)")
        pairs.append((r, q, common.check_tolerance(tol, f"{qry}: metadata 'tolerance_m'")))
    ts = training_set(pairs, envs or None, needed, progress=True)
    monitor, report = train_monitor(
        ts,
        kind=args.kind,
        preset=args.preset,
        layout=layouts,
        alpha=alphas,
        epochs=epochs,
        target_precision=args.target_precision,
        min_inlier_share=args.min_inlier_share,
        calibration=args.calibration,
        seed=args.seed,
        self_calibrate=False if args.no_self_calibration else None,
    )
    out.parent.mkdir(parents=True, exist_ok=True)  # Monitor.save writes only into an existing folder
    monitor.save(out)  # atomic: a pid-named temporary that a later run can sweep, then one rename
    print(report)
    common.warn(report.low_recall_warning())
    print(f"wrote {out}")
    return 0


def _train_on_logs(args: argparse.Namespace, out: Path) -> int:
    """``vprfuse train --matches DIR ...``: the score-only MLP monitor (vprfuse.integrity.log_training)."""
    from vprfuse.app.inputs import parse_window, read_log
    from vprfuse.integrity.log_training import train_log_monitor

    if args.pair:
        raise ConfigError("give --pair or --matches, not both (a monitor verifies one kind of input)")
    if args.kind != "mlp" or args.preset != "auto":
        raise ConfigError("--matches trains --kind mlp with --preset auto (svm and thresholds need descriptors)")
    n = len(args.matches)
    tols, envs = args.tolerance or [], args.env or []
    if tols and len(tols) not in (1, n):
        raise ConfigError(f"--tolerance: give one value, or one per --matches ({n}), got {len(tols)}")
    if envs and len(envs) != n:
        raise ConfigError(f"--env: give one environment per --matches ({n}), got {len(envs)}")
    window = parse_window(args.window)
    logs = [
        read_log(path, args.odometry_noise, window, (tols[i if len(tols) > 1 else 0] if tols else None))
        for i, path in enumerate(args.matches)
    ]
    monitor, report = train_log_monitor(
        logs,
        environments=envs or None,
        layout=args.layout,
        alpha=args.alpha,
        epochs=args.epochs,
        target_precision=args.target_precision,
        min_inlier_share=args.min_inlier_share,
        calibration=args.calibration,
        seed=args.seed,
        progress=True,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    monitor.save(out)
    print(report)
    print(f"wrote {out}")
    return 0
