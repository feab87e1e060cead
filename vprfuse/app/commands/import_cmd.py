"""``vprfuse import FORMAT INPUT... --out DIR``: another tool's log as a matched log
(:mod:`vprfuse.datasets.importers`).

Kept apart from the rest of the command line: it registers its own sub-commands on the parser, calls the importer
and says what it wrote.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["add_import_parser", "cmd_import"]


#: Stands in a help text for the importer's own default of that option, filled in only when the help is printed.
_IMPORTER_DEFAULT = "<importer default>"


class _ImporterDefaults(argparse.HelpFormatter):
    """Fills in :data:`_IMPORTER_DEFAULT` from the importer module (``DEFAULT_<DEST>``) when a help text is printed:
    that module imports numpy, which building the parser for ``--help`` or a usage error should not wait for."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = super()._get_help_string(action)
        if text and _IMPORTER_DEFAULT in text:
            from vprfuse.datasets.importers import tuc_slam

            text = text.replace(_IMPORTER_DEFAULT, f"{getattr(tuc_slam, 'DEFAULT_' + action.dest.upper()):g}")
        return text


def add_import_parser(sub: Any) -> None:
    """Register ``import`` and one sub-command per importer on the command line's sub-parsers (an option left out
    is None and the importer's own default applies)."""
    p = sub.add_parser("import", help="another tool's log (TUC SLAM, ...) as a matched log (docs/matched_logs.md)")
    formats = p.add_subparsers(dest="format", metavar="FORMAT", required=True)
    t = formats.add_parser(
        "tuc-slam",
        help="a TUC SLAM sequence, as localization against the robot's earlier path",
        formatter_class=_ImporterDefaults,
    )
    t.add_argument("input", metavar="INPUT", help="the sequence's *_Input.txt (odom2 and loop lines)")
    t.add_argument("gt", metavar="GT", help="the sequence's *_GT.txt (point2 and angle lines)")
    t.add_argument("--out", required=True, metavar="DIR", help="matched-log folder to write")
    t.add_argument(
        "--min-gap-s",
        type=float,
        help=f"exclude matches closer than this in time (default {_IMPORTER_DEFAULT} s)",
    )
    t.add_argument(
        "--min-travel-m",
        type=float,
        help=f"exclude matches with less wheel odometry travelled between them (default {_IMPORTER_DEFAULT} m)",
    )
    t.add_argument(
        "--noise",
        choices=("rate", "per_sample"),
        default="rate",
        help="read the odometry's variances per second (rate, default) or per sample",
    )
    t.add_argument("--tolerance", dest="tolerance_m", type=float, default=1.0, help="tolerance recorded in the log (m)")
    t.add_argument("--force", action="store_true", help="replace an existing output folder that vprfuse wrote")
    t.set_defaults(func=cmd_import)


def cmd_import(args: argparse.Namespace) -> int:
    """Run the importer named by ``args.format`` and print a one-line summary."""
    from vprfuse.datasets.importers import get_importer
    from vprfuse.datasets.matched_log import META_NAME, read_matched_log

    imp = get_importer(args.format)
    inputs = [getattr(args, name.lower()) for name in imp.inputs]
    given = {k: getattr(args, k) for k in imp.options if getattr(args, k) is not None}  # others: the importer's
    out = imp(*inputs, args.out, replace=args.force, **given)
    log = read_matched_log(out)  # what was written reads back
    ex = json.loads((out / META_NAME).read_text()).get("exclusion", {})
    excluded = ", ".join(
        f"{v} {k.removeprefix('excluded_').replace('_', ' ')}" for k, v in ex.items() if k.startswith("excluded_")
    )
    print(
        f"{out}: {len(log)} query frames, {len(log.match_frame)} candidates"
        + (f"; excluded {excluded}" * bool(excluded))
    )
    return 0
