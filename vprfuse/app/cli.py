"""The ``vprfuse`` command line: :func:`main`, over the parser (:mod:`vprfuse.app.parser`), the process handling
(:mod:`vprfuse.app.process`: signals, pipes, exit codes) and the commands (:mod:`vprfuse.app.commands`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from vprfuse.app.parser import build_parser, joined_datum
from vprfuse.app.process import guarded_streams, interruptible, report_errors

__all__ = ["build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``vprfuse`` with ``argv`` (default: the process's arguments); the exit code (:mod:`vprfuse.app.process`)."""
    with guarded_streams():
        parser = build_parser()
        try:
            args = parser.parse_args(joined_datum(sys.argv[1:] if argv is None else list(argv)))
        except SystemExit as exc:  # --help, --version, or a usage error already reported in one line
            return exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 2
        if getattr(args, "func", None) is None:
            parser.print_help()
            return 0
        return interruptible(lambda: report_errors(_run, args), args, as_program=argv is None)


def _run(args: argparse.Namespace) -> int:
    from vprfuse.app.commands.common import config_tables

    config_tables(args)  # a mistake in the --config file is reported before any work
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
