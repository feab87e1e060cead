"""``vprfuse inspect BAG``: a bag's topics, types, counts, rates and duration, and the topic flags to use."""

from __future__ import annotations

import argparse

from vprfuse.app.commands import common


def cmd_inspect(args: argparse.Namespace) -> int:
    """Print the bag's summary and the topic flags it suggests; exit code 0."""
    from vprfuse.datasets.bags import inspect

    info = common.warnings_to_stderr(inspect, args.bag, allow_partial=args.allow_partial)
    print(info)
    print("\nsuggested topics:")
    suggestion = {k: v for k, v in info.suggest_topics().items() if v}
    if not suggestion:
        print("  (no image, odometry or ground-truth topic recognised)")
    for k, v in suggestion.items():
        print(f"  --{k.removesuffix('_topic')}-topic {v}")
    return 0
