"""``vprfuse sweep MANIFEST``: many pairs x policies x modes on Dask (:mod:`vprfuse.app.sweep`)."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from vprfuse.app import process


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run the manifest's sweep into ``--out``; 0, 4 where some pairs failed, 128+n when interrupted."""
    from vprfuse.app.manifest import load_manifest
    from vprfuse.app.sweep import sweep

    manifest = load_manifest(args.manifest)  # every problem before any work
    try:
        rows = sweep(manifest, args.out, args.scheduler, args.workers, resume=args.resume, force=args.force)
    except KeyboardInterrupt as exc:
        pairs = Path(args.out) / "pairs"
        state = (
            f"finished pairs are kept in {pairs}; rerun with --resume"
            if pairs.is_dir() and any(pairs.iterdir())
            else "no pair had finished"
        )
        return process.report_interrupt(getattr(exc, "signum", signal.SIGINT), state)
    failed = sorted({r["pair"] for r in rows if r["status"] == "error"})
    n = len({r["pair"] for r in rows})
    print(f"{n - len(failed)} of {n} pairs ok; wrote {args.out}/results.csv, summary.md, heatmap.png, pairs/")
    for name in failed:
        print(f"  failed: {name}: {next(r['error'] for r in rows if r['pair'] == name)}", file=sys.stderr)
    return 4 if failed else 0
