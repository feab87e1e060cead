"""The ``vprfuse`` command line: a thin layer over the library.

Exit codes: 0 success, 2 a user error (one line on stderr), 1 an internal error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from datasets.errors import InputError
from fusion import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vprfuse",
        description="Robot localization that trusts VPR only where a learned integrity monitor verifies it.",
    )
    parser.add_argument("--version", action="version", version=f"vprfuse {__version__}")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (InputError, FileNotFoundError, FileExistsError) as exc:
        print(f"vprfuse: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vprfuse: interrupted; no output was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
