"""Run every benchmark in this folder (``make bench``); each prints its own table beside its baseline.

``python -m benchmarks.run_all [--quick] [names...]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("names", nargs="*", help="benchmark module names (default: all bench_*.py)")
    ap.add_argument("--quick", action="store_true", help="pass --quick to each benchmark (a smoke run)")
    args = ap.parse_args(argv)
    here = Path(__file__).parent
    names = args.names or sorted(p.stem for p in here.glob("bench_*.py"))
    failed = []
    for name in names:
        print(f"\n===== {name} =====", flush=True)
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", f"benchmarks.{name}"] + (["--quick"] if args.quick else [])
        rc = subprocess.call(cmd, cwd=here.parent)
        print(f"----- {name}: exit {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
