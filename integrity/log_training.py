"""Training a monitor on matched logs: the score-only layouts, fitted by the same selection, calibration and
operating-point rules as the descriptor monitors (:func:`vprfuse.integrity.selection.fit_mlp`).

A :class:`LogTrainingSet` is the matched-log counterpart of :class:`~vprfuse.integrity.training.TrainingSet`: one
row per query frame of each log (its best candidate), labelled against the log's ground truth. Model selection folds
as for pairs: one per environment where two or more are tagged, else one per log, else two contiguous halves of the
one log.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vprfuse.datasets.matched_log import MatchedLog
from vprfuse.errors import ConfigError, MonitorFileError
from vprfuse.integrity.log_features import LOG_LAYOUTS, log_features, log_labels
from vprfuse.integrity.precision_recall import acceptance_metrics

__all__ = ["LOG_KINDS", "LogTrainingSet", "check_log_monitor", "log_training_set", "train_log_monitor"]

#: Monitor kinds a matched log can train (the SVM and the distance thresholds need descriptor distances).
LOG_KINDS = ("mlp",)
#: Epoch counts searched by default: a matched log has one row per keyframe (hundreds, not the tens of thousands of a
#: descriptor pair), so the few epochs of ``AUTO_EPOCHS`` are a few dozen optimiser steps; these give a few thousand.
LOG_EPOCHS: tuple[int, ...] = (50, 150, 300)
#: What a matched-log monitor records in place of a descriptor.
LOG_DESCRIPTOR = "matched-log scores"


@dataclass
class LogTrainingSet:
    """Labelled frames of several matched logs with every score-only layout.

    Attributes
    ----------
    pairs : list of MatchedLog
        The logs (named ``pairs`` as the training set of traverse pairs names its items, so the fold rules are
        shared).
    per_log : list of dict of str to ndarray
        Each log's features, layout to (N_i, width).
    per_log_labels : list of ndarray
        Each log's labels, (N_i,).
    environments : list of str or None
    """

    pairs: list[MatchedLog]
    per_log: list[dict[str, np.ndarray]]
    per_log_labels: list[np.ndarray]
    environments: list[str | None] = field(default_factory=list)

    def features(self, layout: str) -> np.ndarray:
        """Stacked features of ``layout``, shape (N, width)."""
        if layout not in self.per_log[0]:
            raise ConfigError(f"training: layout {layout!r} was not computed; expected one of {self.layouts}")
        return np.concatenate([f[layout] for f in self.per_log])

    @property
    def layouts(self) -> list[str]:
        return list(self.per_log[0])

    @property
    def labels(self) -> np.ndarray:
        return np.concatenate(self.per_log_labels)

    @property
    def pair_index(self) -> np.ndarray:
        return np.concatenate([np.full(len(y), i) for i, y in enumerate(self.per_log_labels)])


def log_training_set(
    logs: Sequence[MatchedLog],
    environments: Sequence[str | None] | None = None,
    layouts: Sequence[str] = tuple(LOG_LAYOUTS),
) -> LogTrainingSet:
    """Featurise and label every log (each needs ground truth)."""
    logs = list(logs)
    if not logs:
        raise ConfigError("training: at least one matched log is needed")
    for i, log in enumerate(logs):
        if not isinstance(log, MatchedLog):
            raise ConfigError(f"training: log {i} must be a MatchedLog, got {type(log).__name__}")
    directions = {log.score_direction for log in logs}
    if len(directions) > 1:
        raise ConfigError("training: the logs mix similarity and distance scores; a monitor verifies one front end")
    envs: list[str | None] = [None] * len(logs)
    if environments is not None:
        envs = [None if e is None else str(e) for e in environments]
    if len(envs) != len(logs):
        raise ConfigError(f"training: {len(envs)} environment tags for {len(logs)} logs; give one per log")
    return LogTrainingSet(logs, [log_features(log, layouts) for log in logs], [log_labels(log) for log in logs], envs)


def train_log_monitor(
    logs: Sequence[MatchedLog] | LogTrainingSet,
    *,
    environments: Sequence[str | None] | None = None,
    layout: str | Sequence[str] | None = None,
    alpha: float | Sequence[float] | None = None,
    epochs: int | Sequence[int] | None = None,
    target_precision: float | None = None,
    min_inlier_share: float | None = None,
    calibration: str = "platt",
    seed: int = 0,
    progress: bool = False,
) -> tuple[Any, Any]:
    """Fit the MLP monitor on matched logs (the ``auto`` preset of
    :func:`~vprfuse.integrity.training.train_monitor`: selection over the score-only layouts, calibration, the
    operating point reaching ``target_precision`` on every held-out fold).

    Returns
    -------
    monitor : MLPMonitor
        Its ``training_context`` records ``descriptor = "matched-log scores"``, the score direction and the logs.
    report : TrainingReport
    """
    from vprfuse.integrity.selection import fit_mlp
    from vprfuse.integrity.training import check_training_labels

    layouts = None if layout is None else ((layout,) if isinstance(layout, str) else tuple(layout))
    for name in layouts or ():
        if name not in LOG_LAYOUTS:
            raise ConfigError(
                f"training: layout {name!r} needs descriptors; a matched log gives {', '.join(LOG_LAYOUTS)}"
            )
    ts = logs if isinstance(logs, LogTrainingSet) else log_training_set(logs, environments)
    check_training_labels(ts.labels)

    def as_tuple(v: Any) -> tuple | None:
        return None if v is None else ((v,) if isinstance(v, int | float) else tuple(v))

    monitor, report = fit_mlp(
        ts,
        layouts=layouts or tuple(ts.layouts),
        alphas=as_tuple(alpha),
        epochs=as_tuple(epochs) or LOG_EPOCHS,
        target_precision=target_precision,
        calibration=calibration,
        min_inlier_share=min_inlier_share,
        seed=seed,
        progress=progress,
    )
    monitor.training_context = {
        "descriptor": LOG_DESCRIPTOR,
        "descriptor_dim": None,
        "score_direction": ts.pairs[0].score_direction,
        "layout": monitor.layout,
        "tolerances_m": [float(log.tolerance_m) for log in ts.pairs],
        "pairs": [[log.source, log.metadata.get("window_s")] for log in ts.pairs],
        "environments": list(ts.environments),
        "samples": int(ts.labels.size),
    }
    m = acceptance_metrics(monitor.predict(ts.features(monitor.layout)), ts.labels)
    report.in_sample = {k: float(m[k]) for k in ("precision", "recall", "accepted_fraction")}
    monitor.training_report = report.to_dict()
    return monitor, report


def check_log_monitor(monitor: Any, log: MatchedLog, name: str = "monitor") -> None:
    """Raise :class:`MonitorFileError` unless ``monitor`` reads a layout ``log`` has, trained on the same score
    direction."""
    if monitor.layout not in LOG_LAYOUTS:
        raise MonitorFileError(
            f"{name}: reads layout {monitor.layout!r} (descriptor statistics), which the matched log {log.source} "
            f"does not have; train one on matched logs with 'vprfuse train --matches DIR'"
        )
    ctx = getattr(monitor, "training_context", None) or {}
    want = ctx.get("score_direction")
    if want is not None and want != log.score_direction:
        raise MonitorFileError(
            f"{name}: trained on {want} scores but {log.source} has {log.score_direction} scores; train it on logs "
            "of the front end it verifies"
        )
