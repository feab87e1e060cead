"""``vprfuse demo``: the whole job on embedded synthetic worlds (:mod:`vprfuse.app.demo`)."""

from __future__ import annotations

import argparse


def cmd_demo(args: argparse.Namespace) -> int:
    """Run the demo into ``--out``; exit code 0."""
    from vprfuse.app.demo import run_demo

    run_demo(
        args.out,
        quick=args.quick,
        seed=args.seed,
        force=args.force,
        descriptor=args.descriptor,
        select_monitor=True if args.select_monitor else None,
    )
    return 0
