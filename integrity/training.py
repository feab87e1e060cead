"""Training the monitors: the one entry point, :func:`train_monitor`, used by the CLI, the demo and the notebooks.

A training set holds one sample per query of each (reference, query, tolerance) pair; as in the paper
(docs/paper.md §3) several pairs are fused. What :func:`train_monitor` does with it depends on ``preset``:

* ``"paper"``: the paper's MLP exactly (layout 192, alpha 3, 50 epochs of batch 8 at lr 1e-5, the authors' batching,
  accept where the raw output is >= 0.5); no selection, no calibration.
* ``"auto"`` (default): model selection, calibration and an operating point, all from held-out data
  (:mod:`vprfuse.integrity.selection`). The folds are the environments when the pairs are tagged with two or more,
  else the pairs, else two contiguous halves of the one pair. Every candidate (layout x alpha x epochs) is scored by
  its mean held-out average precision; the best is refitted on every pair. Its held-out scores calibrate
  ``predict_proba`` and set the threshold that reaches ``target_precision`` on every held-out fold, also on worlds
  with as few as ``min_inlier_share`` good matches.

Every monitor it returns records what it was trained on (descriptor name and dimension, layout, pairs,
tolerances, environments) in ``training_context`` and the selection and calibration in ``training_report``, both
saved with the monitor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vprfuse.datasets.gt_frame import share_ground_truth_frame
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError, DataError

# the checks, the features and the report live in their own modules (inference uses the first two, model selection
# fills the report); their names stay importable from here
from vprfuse.integrity.checks import check_monitor_fits, check_pair, check_tolerance
from vprfuse.integrity.matching import VPRMatches, ground_truth
from vprfuse.integrity.pair_features import pair_features
from vprfuse.integrity.precision_recall import acceptance_metrics
from vprfuse.integrity.report import TrainingReport

__all__ = [
    "KINDS",
    "layouts_read",
    "MIN_PER_CLASS",
    "MIN_SAMPLES",
    "PRESETS",
    "LabelledMatches",
    "TrainingReport",
    "TrainingSet",
    "check_monitor_fits",
    "check_pair",
    "check_tolerance",
    "descriptor_context",
    "label_pair",
    "pair_features",
    "train_monitor",
    "training_set",
]

#: Monitor kinds :func:`train_monitor` fits ("np"/"nr": the naive thresholds matched to a reference monitor).
KINDS = ("mlp", "svm", "threshold", "np", "nr")
#: Training presets.
PRESETS = ("auto", "paper")
#: Every layout a training set can provide.
ALL_LAYOUTS = ("192", "48", "svm", "distance", "48+odo", "odo")
#: Fewer training samples than this, or fewer than :data:`MIN_PER_CLASS` of either class, are refused.
MIN_SAMPLES = 50
MIN_PER_CLASS = 5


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


def _training_pair(i: int, item: Any) -> tuple[Traverse, Traverse, float]:
    """One ``(reference, query, tolerance_m)`` of a training set, checked."""
    if not (isinstance(item, (tuple, list)) and len(item) == 3):
        raise ConfigError(f"training: pair {i} must be (reference, query, tolerance_m), got {type(item).__name__}")
    r, q, t = item
    check_pair(r, q)
    return r, q, check_tolerance(t, f"training: pair {i}: tolerance_m")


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
    query = share_ground_truth_frame(reference, query)  # a geodetic ground truth about the reference's datum
    m = pair_features(reference, query, tolerance_m, layouts, max_elements, progress)
    assert query.gt_xyyaw is not None and reference.gt_xyyaw is not None  # check_pair refuses a pair without
    gt = ground_truth(query.gt_xyyaw[:, :2], reference.gt_xyyaw[:, :2], m.match_index, tolerance_m)
    return LabelledMatches(m, gt.true_index, gt.error_m, gt.labels, float(tolerance_m))


@dataclass
class TrainingSet:
    """Labelled matches of several training pairs, with every layout, and what they were made of.

    Attributes
    ----------
    pairs : list of (Traverse, Traverse, float)
        ``(reference, query, tolerance_m)``.
    per_pair : list of LabelledMatches
    environments : list of str or None
        Environment tag of each pair (None: untagged).
    """

    pairs: list[tuple[Traverse, Traverse, float]]
    per_pair: list[LabelledMatches]
    environments: list[str | None] = field(default_factory=list)

    def features(self, layout: str) -> np.ndarray:
        """Stacked features of ``layout``, shape (N, LAYOUTS[layout])."""
        if layout not in self.per_pair[0].matches.features:
            raise ConfigError(f"training set: layout {layout!r} was not computed; expected one of {self.layouts}")
        return np.concatenate([p.matches.features[layout] for p in self.per_pair])

    @property
    def layouts(self) -> list[str]:
        return list(self.per_pair[0].matches.features)

    @property
    def labels(self) -> np.ndarray:
        """1 where the best match is in tolerance, shape (N,)."""
        return np.concatenate([p.labels for p in self.per_pair])

    @property
    def pair_index(self) -> np.ndarray:
        """Which pair each row came from, shape (N,), int."""
        return np.concatenate([np.full(len(p.labels), i) for i, p in enumerate(self.per_pair)])

    def subset(self, pairs: Sequence[int]) -> TrainingSet:
        """The training set of some of the pairs (by index)."""
        idx = list(pairs)
        return TrainingSet(
            [self.pairs[i] for i in idx], [self.per_pair[i] for i in idx], [self.environments[i] for i in idx]
        )


def training_set(
    pairs: Sequence[tuple[Traverse, Traverse, float]],
    environments: Sequence[str | None] | None = None,
    layouts: Sequence[str] = ALL_LAYOUTS,
    max_elements: int = 2**24,
    progress: bool = False,
) -> TrainingSet:
    """Match and label every ``(reference, query, tolerance_m)`` pair, computing ``layouts`` once for all.

    Parameters
    ----------
    environments : sequence of str, optional
        One tag per pair (e.g. ``["office", "office", "campus"]``): model selection then holds out one environment
        at a time. Default: each query's ``metadata["environment"]`` where present.
    """
    if not pairs:
        raise ConfigError("training: at least one (reference, query) pair is needed")
    pairs = [_training_pair(i, item) for i, item in enumerate(pairs)]
    _check_same_descriptor(pairs)
    if environments is None:
        environments = [q.metadata.get("environment") for _, q, _ in pairs]
    elif len(environments) != len(pairs):
        raise ConfigError(f"training: {len(environments)} environment tags for {len(pairs)} pairs; give one per pair")
    per_pair = [label_pair(r, q, tol, layouts, max_elements, progress) for r, q, tol in pairs]
    return TrainingSet(pairs, per_pair, [None if e is None else str(e) for e in environments])


def train_monitor(
    pairs: Sequence[tuple[Traverse, Traverse, float]] | TrainingSet,
    kind: str = "mlp",
    *,
    preset: str = "auto",
    environments: Sequence[str | None] | None = None,
    layout: str | Sequence[str] | None = None,
    alpha: float | Sequence[float] | None = None,
    epochs: int | Sequence[int] | None = None,
    target_precision: float | None = None,
    min_inlier_share: float | None = None,
    calibration: str = "platt",
    reference: Any = None,
    mlp_params: dict[str, Any] | None = None,
    seed: int = 0,
    progress: bool = True,
    self_calibrate: bool | None = None,
) -> tuple[Any, TrainingReport]:
    """Fit one monitor of ``kind`` on training pairs; the one training entry point.

    Parameters
    ----------
    pairs : sequence of (Traverse, Traverse, float) or TrainingSet
        ``(reference, query, tolerance_m)`` pairs, or a :class:`TrainingSet` already built (to fit several kinds on
        the same matches).
    kind : {"mlp", "svm", "threshold", "np", "nr"}
        ``"threshold"``: the distance threshold of best training accuracy; ``"np"`` / ``"nr"``: the paper's naive
        thresholds whose precision / query recall match ``reference``'s in-sample verdicts (docs/paper.md §5).
    preset : {"auto", "paper"}
        MLP only; see the module docstring.
    environments : sequence of str, optional
        One environment tag per pair (ignored when ``pairs`` is a TrainingSet).
    layout, alpha, epochs : optional
        MLP: a value or a list of values; ``"auto"`` searches these instead of its defaults
        (:data:`vprfuse.integrity.selection.AUTO_LAYOUTS`, ``AUTO_ALPHAS``, ``AUTO_EPOCHS``), ``"paper"`` uses the
        single value given instead of the paper's.
    target_precision : float, optional
        ``"auto"``: precision the acceptance threshold must reach on held-out data (default
        :data:`vprfuse.integrity.selection.DEFAULT_TARGET_PRECISION`).
    min_inlier_share : float, optional
        ``"auto"``: the threshold keeps ``target_precision`` down to worlds with this share of in-tolerance matches
        (default :data:`vprfuse.integrity.selection.DEFAULT_MIN_INLIER_SHARE`).
    calibration : {"platt", "isotonic"}
        ``"auto"``: how ``predict_proba`` is calibrated (:mod:`vprfuse.integrity.calibration`).
    reference : Monitor, optional
        ``"np"`` / ``"nr"``: the monitor whose in-sample verdicts the thresholds match.
    mlp_params : dict, optional
        Further :class:`~vprfuse.integrity.mlp.MLPMonitor` parameters (e.g. ``lr``, ``batch_size``).
    seed : int
        Seeds every fit (and so the selection).
    progress : bool
        tqdm bars.
    self_calibrate : bool, optional
        ``"auto"``: judge each log by a threshold re-fitted on its own scores (default on,
        :mod:`vprfuse.integrity.self_calibration`).

    Returns
    -------
    monitor : Monitor
    report : TrainingReport

    Raises
    ------
    DataError
        Fewer than :data:`MIN_SAMPLES` samples or fewer than :data:`MIN_PER_CLASS` of either class.
    ConfigError
        An unknown kind, preset or parameter.
    """
    if kind not in KINDS:
        raise ConfigError(f"training: kind must be one of {', '.join(KINDS)}; got {kind!r}")
    if preset not in PRESETS:
        raise ConfigError(f"training: preset must be one of {', '.join(PRESETS)}; got {preset!r}")
    from vprfuse.integrity.monitor import Monitor

    if reference is not None and not isinstance(reference, Monitor):
        raise ConfigError(f"training: 'reference' must be a fitted monitor, got {type(reference).__name__}")
    mlp_only: dict[str, Any] = {
        "layout": layout,
        "alpha": alpha,
        "epochs": epochs,
        "target_precision": target_precision,
    }
    mlp_only |= {"min_inlier_share": min_inlier_share, "mlp_params": mlp_params, "self_calibrate": self_calibrate}
    given = [k for k, v in mlp_only.items() if v is not None]
    if kind != "mlp" and given:
        raise ConfigError(f"training: {', '.join(given)} apply to kind 'mlp', not {kind!r}")
    if isinstance(pairs, TrainingSet):
        ts = pairs
    else:
        needed = layouts_read(kind, preset, layout, reference)
        ts = training_set(pairs, environments, layouts=needed, progress=progress)
    labels = ts.labels
    check_training_labels(labels)
    if kind == "mlp":
        from vprfuse.integrity.selection import fit_mlp

        monitor, report = fit_mlp(
            ts,
            preset=preset,
            layouts=_as_tuple(layout),
            alphas=_as_tuple(alpha),
            epochs=_as_tuple(epochs),
            target_precision=target_precision,
            calibration=calibration,
            min_inlier_share=min_inlier_share,
            mlp_params=mlp_params,
            seed=seed,
            progress=progress,
            self_calibrate=self_calibrate,
        )
    else:
        monitor, report = _fit_baseline(ts, kind, reference)
    monitor.training_context = descriptor_context(ts.pairs, monitor.layout, ts.environments)
    report.in_sample = _in_sample(monitor, ts)
    monitor.training_report = report.to_dict()
    return monitor, report


def layouts_read(kind: str, preset: str, layout: str | Sequence[str] | None, reference: Any) -> tuple[str, ...]:
    """The feature layouts a fit of ``kind`` reads: the training set computes only these."""
    from vprfuse.integrity.selection import AUTO_LAYOUTS, PAPER_MLP

    if kind == "svm":
        return ("svm",)
    if kind == "threshold":
        return ("distance",)
    if kind in ("np", "nr"):
        return ("distance",) if reference is None else tuple(dict.fromkeys(("distance", reference.layout)))
    if layout is None:
        return (PAPER_MLP["layout"],) if preset == "paper" else AUTO_LAYOUTS
    names = tuple(str(name) for name in (_as_tuple(layout) or ()))
    unknown = [name for name in names if name not in AUTO_LAYOUTS]
    if unknown:  # refused here, before the training set's matching
        raise ConfigError(f"training: unknown MLP layout {unknown[0]!r}; expected some of {', '.join(AUTO_LAYOUTS)}")
    return names


def _fit_baseline(ts: TrainingSet, kind: str, reference: Any) -> tuple[Any, TrainingReport]:
    from vprfuse.integrity.svm import SVMMonitor
    from vprfuse.integrity.thresholds import ThresholdMonitor, calibrate_naive_thresholds

    labels = ts.labels
    report = TrainingReport(kind=kind, preset="paper", samples=int(labels.size), in_tolerance_share=labels.mean())
    if kind == "svm":
        return SVMMonitor().fit(ts.features("svm"), labels), report
    if kind == "threshold":
        return ThresholdMonitor().fit(ts.features("distance"), labels), report
    if reference is None:
        raise ConfigError(f"training: kind {kind!r} needs the reference monitor whose verdicts it matches")
    verdicts = reference.predict(_layout_features(ts, reference.layout))
    naive = calibrate_naive_thresholds(ts.features("distance")[:, 0], labels, verdicts)
    report.naive = naive
    report.chosen = {"threshold_distance": float(naive.n_p if kind == "np" else naive.n_r)}
    return naive.monitors()["n_p" if kind == "np" else "n_r"], report


def _layout_features(ts: TrainingSet, layout: str) -> np.ndarray:
    if layout not in ts.layouts:
        raise ConfigError(f"training: the reference monitor reads layout {layout!r}, not in this training set")
    return ts.features(layout)


def _in_sample(monitor: Any, ts: TrainingSet) -> dict[str, float]:
    m = acceptance_metrics(monitor.predict(ts.features(monitor.layout)), ts.labels)
    return {k: float(m[k]) for k in ("precision", "recall", "accepted_fraction")}


def _as_tuple(value: Any) -> tuple | None:
    if value is None:
        return None
    if isinstance(value, str | int | float):
        return (value,)
    return tuple(value)


def check_training_labels(labels: np.ndarray) -> None:
    """Refuse training data that are too few or of one class, with one line saying what is needed."""
    n = int(labels.size)
    n_in = int(np.sum(labels))
    if n < MIN_SAMPLES or min(n_in, n - n_in) < MIN_PER_CLASS:
        raise DataError(
            f"training: {n} samples, {n_in} in tolerance and {n - n_in} out; at least {MIN_SAMPLES} samples with "
            f"{MIN_PER_CLASS} of each class are needed (a monitor learns what a wrong match looks like from wrong "
            "matches): add pairs, e.g. an adverse-condition query, or check --tolerance"
        )


def _check_same_descriptor(pairs: list[tuple[Traverse, Traverse, float]]) -> None:
    named = {q.metadata.get("descriptor") for _, q, _ in pairs} | {r.metadata.get("descriptor") for r, _, _ in pairs}
    names = {str(n) for n in named if n is not None}
    dims = {tr.descriptors.shape[1] for r, q, _ in pairs for tr in (r, q) if tr.descriptors is not None}
    if len(names) > 1 or len(dims) > 1:
        raise DataError(
            f"training: the pairs use different descriptors ({sorted(names)}, dimensions {sorted(dims)}); "
            "a monitor is trained on one descriptor"
        )


def descriptor_context(
    pairs: Sequence[tuple[Traverse, Traverse, float]],
    layout: str | None = None,
    environments: Sequence[str | None] | None = None,
) -> dict:
    """What a monitor must be applied consistently with: descriptor name and dimension, layout, pairs, tolerances."""
    ref = pairs[0][0]
    assert ref.descriptors is not None  # checked by the callers (check_pair)
    name = ref.metadata.get("descriptor") or pairs[0][1].metadata.get("descriptor")
    return {
        "descriptor": name,
        "descriptor_dim": int(ref.descriptors.shape[1]),
        "layout": layout,
        "tolerances_m": [float(t) for _, _, t in pairs],
        "pairs": [[r.source, q.source] for r, q, _ in pairs],
        "environments": list(environments) if environments is not None else [None] * len(pairs),
        "samples": int(sum(len(q) for _, q, _ in pairs)),
    }
