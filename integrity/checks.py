"""Checks of what a monitor is given, shared by training and inference: a tolerance, a (reference, query) pair of
traverses and whether a trained monitor fits a traverse's descriptors. Each raises one of the project's errors with a
line naming what was wrong.
"""

from __future__ import annotations

import math
from typing import Any

from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError, DataError, MonitorFileError

__all__ = ["check_monitor_fits", "check_pair", "check_tolerance"]


def check_tolerance(tolerance_m: Any, where: str) -> float:
    """``tolerance_m`` as a float, metres; a :class:`ConfigError` naming ``where`` unless it is a positive number."""
    try:
        tol = math.nan if isinstance(tolerance_m, (str, bytes, bool)) else float(tolerance_m)
    except (TypeError, ValueError):
        tol = math.nan
    if not (math.isfinite(tol) and tol > 0):
        raise ConfigError(f"{where} must be a positive number of metres, got {tolerance_m!r}")
    return tol


def check_pair(reference: Traverse, query: Traverse, need_query_gt: bool = True) -> None:
    """Raise :class:`DataError` unless both traverses carry compatible descriptors and the needed ground truth
    (:class:`ConfigError` where they are not traverses at all)."""
    for role, tr in (("reference", reference), ("query", query)):
        if not isinstance(tr, Traverse):
            raise ConfigError(
                f"argument '{role}' must be a Traverse (vprfuse.read_traverse, Traverse.load, make_pair), "
                f"got {type(tr).__name__}"
            )
        if tr.descriptors is None:
            raise DataError(f"{tr.source}: {role} traverse has no field 'descriptors'; extract it with --descriptor")
    ref_w, qry_w = (getattr(t, "whitening", None) for t in (reference, query))
    if (ref_w is None) != (qry_w is None) or (
        ref_w is not None and qry_w is not None and ref_w.fingerprint != qry_w.fingerprint
    ):
        raise DataError(
            f"{query.source}: the query must be whitened with the reference's own whitening "
            f"(extract it with --whiten-from {reference.source})"
        )
    ref_dim, qry_dim = reference.descriptors.shape[1], query.descriptors.shape[1]  # type: ignore[union-attr]
    if ref_dim != qry_dim:
        raise DataError(
            f"{query.source}: query descriptors have dimension {qry_dim}, "
            f"the reference {reference.source} has {ref_dim}; use the same descriptor for both"
        )
    if reference.gt_xyyaw is None:
        raise DataError(f"{reference.source}: reference traverse has no ground-truth poses (field 'gt_xyyaw')")
    if need_query_gt and query.gt_xyyaw is None:
        raise DataError(f"{query.source}: query traverse has no ground-truth poses (field 'gt_xyyaw'), needed here")


def check_monitor_fits(monitor: Any, traverse: Traverse, name: str = "monitor", allow_unrecorded: bool = False) -> None:
    """Raise :class:`MonitorFileError` when ``traverse``'s descriptors are not what ``monitor`` was trained on.

    The 192 statistics have the same width for any descriptor, so a mismatch would otherwise pass silently and give
    meaningless verdicts. A monitor without a record of its descriptor is refused where the traverse names its
    descriptor, unless ``allow_unrecorded``.
    """
    ctx = getattr(monitor, "training_context", None) or {}
    want, dim = ctx.get("descriptor"), ctx.get("descriptor_dim")
    have = traverse.metadata.get("descriptor")
    have_dim = None if traverse.descriptors is None else int(traverse.descriptors.shape[1])
    if want is None and dim is None:
        if have is not None and not allow_unrecorded:
            raise MonitorFileError(
                f"{name}: no record of the descriptor it was trained on, and {traverse.source} has {have!r} "
                "descriptors; train it with 'vprfuse train' (or vprfuse.train_monitor), or accept the risk with "
                "--allow-unrecorded-monitor"
            )
        return
    if (want and have and want != have) or (dim and have_dim and dim != have_dim):
        raise MonitorFileError(
            f"{name}: trained on {want!r} descriptors ({dim}-d) but {traverse.source} has {have!r} ({have_dim}-d); "
            f"extract the traverses with --descriptor {want} or train a monitor on {have!r} features"
        )
    recorded = ctx.get("layout")
    if recorded and recorded != monitor.layout:
        raise MonitorFileError(f"{name}: reads layout {monitor.layout!r} but records training on {recorded!r}")
