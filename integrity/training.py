"""Training sets for the monitors: one sample per query of each (reference, query) traverse pair.

As in the paper (docs/paper.md §3), several pairs — each with its own tolerance — are fused into one training set.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import VprfuseError
from vprfuse.integrity.matching import VPRMatches, ground_truth, match


@dataclass
class LabelledMatches:
    """VPR matches of one query traverse against its reference, with ground-truth labels.

    Attributes
    ----------
    matches : VPRMatches
        Best match per query and the feature layouts that were asked for.
    true_index : ndarray of int, shape (N,)
        Reference frame nearest to each query's ground-truth position.
    error_m : ndarray, shape (N,)
        Reference-to-reference error ``||ref_xy[true] - ref_xy[match]||`` in metres (docs/paper.md §2).
    labels : ndarray of int, shape (N,)
        1 where ``error_m <= tolerance_m``.
    tolerance_m : float
    """

    matches: VPRMatches
    true_index: np.ndarray
    error_m: np.ndarray
    labels: np.ndarray
    tolerance_m: float


def check_pair(reference: Traverse, query: Traverse, need_query_gt: bool = True) -> None:
    """Raise :class:`VprfuseError` unless both traverses carry compatible descriptors and the needed ground truth."""
    for role, tr in (("reference", reference), ("query", query)):
        if tr.descriptors is None:
            raise VprfuseError(f"{tr.source}: {role} traverse has no field 'descriptors'; extract it with --descriptor")
    ref_w, qry_w = (getattr(t, "whitening", None) for t in (reference, query))
    if (ref_w is None) != (qry_w is None) or (ref_w is not None and ref_w.fingerprint != qry_w.fingerprint):
        raise VprfuseError(
            f"{query.source}: the query must be whitened with the reference's own whitening "
            f"(extract it with --whiten-from {reference.source})"
        )
    ref_name, qry_name = reference.metadata.get("descriptor"), query.metadata.get("descriptor")
    if ref_name and qry_name and ref_name != qry_name:
        raise VprfuseError(
            f"{query.source}: query descriptors are {qry_name!r}, the reference {reference.source} has {ref_name!r}; "
            "use the same descriptor for both"
        )
    if reference.descriptors.shape[1] != query.descriptors.shape[1]:
        raise VprfuseError(
            f"{query.source}: query descriptors have dimension {query.descriptors.shape[1]}, "
            f"the reference {reference.source} has {reference.descriptors.shape[1]}; use the same descriptor for both"
        )
    if reference.gt_xyyaw is None:
        raise VprfuseError(f"{reference.source}: reference traverse has no ground-truth poses (field 'gt_xyyaw')")
    if need_query_gt and query.gt_xyyaw is None:
        raise VprfuseError(f"{query.source}: query traverse has no ground-truth poses (field 'gt_xyyaw'), needed here")


def label_pair(
    reference: Traverse,
    query: Traverse,
    tolerance_m: float,
    layouts: Sequence[str] = ("192",),
    max_elements: int = 2**24,
    progress: bool = False,
) -> LabelledMatches:
    """Match ``query`` against ``reference`` and label each best match against ground truth (docs/paper.md §2)."""
    check_pair(reference, query)
    m = match(
        query.descriptors, reference.descriptors, layouts=tuple(layouts), max_elements=max_elements, progress=progress
    )
    gt = ground_truth(query.gt_xyyaw[:, :2], reference.gt_xyyaw[:, :2], m.match_index, tolerance_m)
    return LabelledMatches(m, gt.true_index, gt.error_m, gt.labels, float(tolerance_m))


def fused_training_set(
    pairs: Sequence[tuple[Traverse, Traverse, float]],
    layouts: Sequence[str] = ("192",),
    max_elements: int = 2**24,
    progress: bool = False,
) -> tuple[dict[str, np.ndarray], np.ndarray, list[LabelledMatches]]:
    """Stack the labelled matches of several ``(reference, query, tolerance_m)`` pairs into one training set.

    Returns
    -------
    features : dict of str to ndarray, shape (N_total, k)
        One matrix per requested layout.
    labels : ndarray of int, shape (N_total,)
    per_pair : list of LabelledMatches
    """
    if not pairs:
        raise VprfuseError("training: at least one (reference, query) pair is needed")
    per_pair = [label_pair(r, q, tol, layouts, max_elements, progress) for r, q, tol in pairs]
    features = {k: np.concatenate([p.matches.features[k] for p in per_pair]) for k in layouts}
    labels = np.concatenate([p.labels for p in per_pair])
    return features, labels, per_pair


def train_monitor(
    pairs: Sequence[tuple[Traverse, Traverse, float]],
    kind: str = "mlp",
    layout: str = "192",
    alpha: float = 3.0,
    epochs: int = 50,
    seed: int = 0,
    progress: bool = True,
):
    """Fit one monitor of ``kind`` ("mlp", "svm" or "threshold") on the fused training set of ``pairs``.

    Returns
    -------
    monitor : Monitor
    summary : str
        One line: samples, in-tolerance share, in-sample precision/recall.
    """
    from vprfuse.integrity.mlp import MLPMonitor
    from vprfuse.integrity.svm import SVMMonitor
    from vprfuse.integrity.thresholds import ThresholdMonitor

    if kind == "mlp":
        monitor = MLPMonitor(layout=layout, alpha=alpha, epochs=epochs, seed=seed, progress=progress)
    elif kind == "svm":
        monitor = SVMMonitor()
    elif kind == "threshold":
        monitor = ThresholdMonitor()
    else:
        raise VprfuseError(f"--kind must be one of mlp, svm, threshold; got {kind!r}")
    features, labels, _ = fused_training_set(pairs, layouts=(monitor.layout,), progress=progress)
    monitor.fit(features[monitor.layout], labels)
    monitor.training_context = descriptor_context(pairs)
    accepted = monitor.predict(features[monitor.layout])
    return monitor, _summary(kind, labels, accepted)


def _summary(kind: str, labels: np.ndarray, accepted: np.ndarray) -> str:
    from vprfuse.integrity.evaluation import acceptance_metrics

    m = acceptance_metrics(accepted, labels)
    return (
        f"{kind} monitor on {len(labels)} samples ({labels.mean():.1%} in tolerance); "
        f"in-sample precision {m['precision']:.3f}, recall {m['recall']:.3f}"
    )


def descriptor_context(pairs: Sequence[tuple[Traverse, Traverse, float]]) -> dict:
    """The facts a monitor must be applied consistently with: descriptor name and dimension, tolerances, sources."""
    ref = pairs[0][0]
    return {
        "descriptor": ref.metadata.get("descriptor"),
        "descriptor_dim": int(ref.descriptors.shape[1]),
        "tolerances_m": [float(t) for _, _, t in pairs],
        "pairs": [[r.source, q.source] for r, q, _ in pairs],
        "samples": int(sum(len(q) for _, q, _ in pairs)),
    }


def check_monitor_fits(monitor, traverse: Traverse, name: str = "monitor") -> None:
    """Raise :class:`VprfuseError` when ``traverse``'s descriptors are not the kind ``monitor`` was trained on.

    The 192 statistics have the same width for any descriptor, so a mismatch would otherwise pass silently and
    give meaningless verdicts.
    """
    ctx = getattr(monitor, "training_context", None) or {}
    want, dim = ctx.get("descriptor"), ctx.get("descriptor_dim")
    have = traverse.metadata.get("descriptor")
    have_dim = None if traverse.descriptors is None else int(traverse.descriptors.shape[1])
    if (want and have and want != have) or (dim and have_dim and dim != have_dim):
        raise VprfuseError(
            f"{name}: trained on {want!r} descriptors ({dim}-d) but {traverse.source} has {have!r} ({have_dim}-d); "
            f"extract the traverses with --descriptor {want} or train a monitor on {have!r} features"
        )
