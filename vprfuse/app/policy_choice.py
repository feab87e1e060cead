"""Which policies a ``smooth`` or ``compare`` run can take, checked before any work: what needs a monitor file, what
needs the query's ground truth, and compare's default list adapted to what was given (saying what it skipped)."""

from __future__ import annotations

from collections.abc import Sequence

from vprfuse.errors import ConfigError, DataError
from vprfuse.fusion.core.policies import get_policy, policy_set

__all__ = ["adapt_to_query", "check_monitor_given", "default_policies"]


def default_policies(mode: str, has_monitor: bool) -> tuple[list[str], str | None]:
    """``compare``'s default list in ``mode``, less what needs a monitor when none is given; and a note naming
    what was skipped (None when nothing was)."""
    names = list(policy_set("compare", mode))
    if has_monitor:
        return names, None
    skipped = [p for p in names if get_policy(p).needs_monitor]
    kept = [p for p in names if p not in skipped]
    return kept, f"no --monitor given: skipping the default policies that need one ({', '.join(skipped)})"


def check_monitor_given(policies: Sequence[str], has_monitor: bool, flag: str) -> None:
    """Raise :class:`ConfigError` where a policy asked for reads the integrity monitor and no ``--monitor`` was
    given."""
    if has_monitor:
        return
    need = [p for p in policies if get_policy(p).needs_monitor]
    if need:
        free = ", ".join(p for p in policy_set("compare") if not get_policy(p).needs_monitor)
        raise ConfigError(
            f"{flag}: {', '.join(repr(p) for p in need)} read the integrity monitor; give --monitor FILE (from "
            f"'vprfuse train'), or choose policies that need none ({free})"
        )


def adapt_to_query(
    policies: Sequence[str], query_has_gt: bool, chosen: bool, query: str
) -> tuple[list[str], str | None]:
    """The policies that can run on a query with or without ground truth, and a note naming what was skipped.

    Parameters
    ----------
    policies : sequence of str
    query_has_gt : bool
        Whether the query traverse has ground-truth poses.
    chosen : bool
        True where the user named the policies (``--policies``): a policy that needs the query's ground truth is
        then an error rather than skipped.
    query : str
        The query's path, for messages.
    """
    if query_has_gt:
        return list(policies), None
    need = [p for p in policies if get_policy(p).needs_query_ground_truth]
    if not need:
        return list(policies), None
    if chosen:
        raise DataError(
            f"{query}: the query has no ground truth, which {', '.join(repr(p) for p in need)} need; drop them "
            "from --policies or extract the query with --gt-topic"
        )
    kept = [p for p in policies if p not in need]
    return kept, f"{query}: the query has no ground truth: skipping {', '.join(need)} (they need it)"
