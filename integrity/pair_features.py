"""The monitor's inputs for one (reference, query) pair: VPR matching plus the feature layouts it reads, the
odometry-consistency ones included. Training labels these features; inference gives them to a trained monitor.
"""

from __future__ import annotations

from collections.abc import Sequence

from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import DataError
from vprfuse.integrity.consistency import add_sequence_layouts, descriptor_layouts
from vprfuse.integrity.matching import VPRMatches, match

__all__ = ["pair_features"]


def pair_features(
    reference: Traverse,
    query: Traverse,
    tolerance_m: float,
    layouts: Sequence[str],
    max_elements: int = 2**24,
    progress: bool = False,
    workers: int | None = None,
    candidates: int = 0,
    standardise: bool = False,
    standardise_lag: int = 0,
) -> VPRMatches:
    """Match ``query`` against ``reference`` and compute ``layouts``, the odometry-consistency ones included.

    ``workers`` matching threads (default: every CPU this process may use); the result does not depend on it.
    ``candidates``, ``standardise``, ``standardise_lag``: also keep each query's nearest references
    (:func:`~vprfuse.integrity.matching.match`).
    """
    layouts = tuple(dict.fromkeys(layouts))
    for role, tr in (("reference", reference), ("query", query)):
        if tr.descriptors is None:
            raise DataError(f"{tr.source}: {role} traverse has no field 'descriptors'; extract it with --descriptor")
    m = match(
        query.descriptors,  # type: ignore[arg-type]  # refused above where None
        reference.descriptors,  # type: ignore[arg-type]
        layouts=descriptor_layouts(layouts),
        max_elements=max_elements,
        progress=progress,
        workers=workers,
        candidates=candidates,
        standardise=standardise,
        standardise_lag=standardise_lag,
    )
    add_sequence_layouts(m.features, layouts, m.match_index, reference.gt_xyyaw, query.odom_xyyaw, tolerance_m)
    m.features = {k: m.features[k] for k in layouts}
    return m
