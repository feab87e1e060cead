"""``vprfuse policies``: the localization policies, their back end, modes and what each does."""

from __future__ import annotations

import argparse


def cmd_policies(args: argparse.Namespace) -> int:
    """Print one line per registered policy; exit code 0."""
    from vprfuse.fusion.core.policies import POLICIES

    width = max(map(len, POLICIES))
    for p in POLICIES.values():
        modes = "/".join(m for m in ("smooth", "causal") if m in p.modes)
        default = " (default in compare)" if "compare" in p.sets else ""
        print(f"{p.name:{width}s}  {p.backend:13s} {modes:13s} {p.description}{default}")
    return 0
