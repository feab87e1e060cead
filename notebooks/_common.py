"""Shared set-up for the notebooks: small synthetic worlds, their descriptors and the trained monitors.

Everything here is built from the installed packages (``datasets``, ``integrity``, ``fusion``) and is deterministic
for a given seed; nothing reads ``../shared/data``. The sizes and training settings are reduced so that each
notebook runs in well under two minutes on two CPU cores; the paper's own settings are noted where they differ.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vprfuse.datasets import TraversePair, make_pair
from vprfuse.integrity import MLPMonitor
from vprfuse.integrity import Monitor
from vprfuse.integrity import SVMMonitor
from vprfuse.integrity import NaiveThresholds
from vprfuse.integrity import LabelledMatches, TrainingSet, acceptance_metrics, train_monitor, training_set

#: World seed shared by every notebook (a seed draws one world per preset; train and test presets never share one).
SEED = 0
#: Image descriptor: patch-normalised downsampled images (SeqSLAM front end), 2048-d for the 32 x 64 renders.
DESCRIPTOR = "sad"
#: Feature layouts computed for every pair: the MLP's 192, the distance-only 48, the SVM's factors, the distance.
LAYOUTS = ("192", "48", "svm", "distance")
#: Reduced MLP training for notebooks: the paper's network and loss with a fixed configuration (no model selection,
#: no calibration: the notebooks show the paper's method). The paper trains 50 epochs of batch 8 at lr 1e-5 (about
#: 67k Adam steps on our ~10k training rows); 10 epochs of batch 32 at lr 1e-3 (about 3.4k steps) reach a similar
#: training loss here in ~10 s. ``alpha`` (weight of out-of-tolerance rows, Eq. 1) is set from the label balance in
#: :func:`train_monitors` unless given.
QUICK_MLP: dict[str, Any] = {"lr": 1e-3, "epochs": 10, "batch_size": 32, "batching": "shuffle", "progress": False}


def environment(name: str) -> str:
    """The environment (``"office"`` or ``"campus"``) of a preset or set name such as ``"office-train-adverse"``."""
    return name.split("-", 1)[0]


def make_sets(
    presets: Iterable[str],
    conditions: Iterable[str] = ("normal", "adverse"),
    seed: int = SEED,
    descriptor: str = DESCRIPTOR,
) -> dict[str, TraversePair]:
    """Generate one (reference, query) pair per preset and query condition, with descriptors.

    Parameters
    ----------
    presets : iterable of str
        Synthetic presets, e.g. ``("office-train",)`` or ``("office", "campus")``.
    conditions : iterable of str
        Query conditions (``"normal"``, ``"adverse"``).
    seed : int
        World seed.
    descriptor : str
        Registered descriptor name.

    Returns
    -------
    dict of str to TraversePair
        Keyed ``"<preset>-<condition>"``, in the order given.
    """
    conditions = tuple(conditions)
    return {f"{p}-{c}": make_pair(p, c, seed=seed, descriptor=descriptor) for p in presets for c in conditions}


@dataclass
class TrainedMonitors:
    """The monitors of the paper's comparison, trained on one fused training set.

    Attributes
    ----------
    mlp : MLPMonitor
        The fused MLP (layout ``"192"``), trained on every training pair.
    svm : dict of str to SVMMonitor
        One SVM per environment, trained on that environment's training pairs (as the authors, docs/paper.md §4).
    naive : NaiveThresholds
        N_P / N_R calibrated against the MLP's in-sample verdicts on the fused training set (docs/paper.md §5).
    features : dict of str to ndarray, shape (N_train, k)
        Fused training features per layout.
    labels : ndarray of int, shape (N_train,)
        1 where the best match is in tolerance.
    groups : ndarray of str, shape (N_train,)
        Training set name of each row.
    per_pair : dict of str to LabelledMatches
    training : TrainingSet
        What :func:`vprfuse.integrity.train_monitor` was given (to fit further monitors on the same matches).
    """

    mlp: MLPMonitor
    svm: dict[str, SVMMonitor]
    naive: NaiveThresholds
    features: dict[str, np.ndarray]
    labels: np.ndarray
    groups: np.ndarray
    per_pair: dict[str, LabelledMatches] = field(default_factory=dict)
    training: TrainingSet | None = None

    def thresholds(self, strict: bool = False) -> dict[str, Monitor]:
        """The N_P / N_R monitors, recording the training data as the monitors :func:`train_monitor` returns do."""
        out = self.naive.monitors(strict=strict)
        for mon in out.values():
            mon.training_context = {**self.mlp.training_context, "layout": mon.layout}
        return out

    def gates(self, env: str, strict: bool = False) -> dict[str, Monitor]:
        """Monitors under the conventional gate names of :class:`~vprfuse.fusion.core.observations.VPRObservations`.

        ``{"monitor": MLP, "svm": SVM of env, "np": N_P, "nr": N_R}``, for :func:`vprfuse.fusion.core.observe.observe`.
        """
        th = self.thresholds(strict=strict)
        return {"monitor": self.mlp, "svm": self.svm[env], "np": th["n_p"], "nr": th["n_r"]}

    def methods(self, env: str, strict: bool = False) -> dict[str, Monitor]:
        """Monitors by gate name, for :mod:`vprfuse.fusion.evaluation.experiments`: ``np, nr, svm, monitor``."""
        th = self.thresholds(strict=strict)
        return {"np": th["n_p"], "nr": th["n_r"], "svm": self.svm[env], "monitor": self.mlp}


def quick_mlp(
    training: TrainingSet, layout: str = "192", alpha: float | None = None, seed: int = SEED, **overrides: Any
) -> MLPMonitor:
    """The notebooks' MLP (:data:`QUICK_MLP`, ``overrides`` on top) fitted by :func:`vprfuse.integrity.train_monitor`.

    ``alpha`` defaults to the label balance (in-tolerance share / out-of-tolerance share).
    """
    params = {**QUICK_MLP, **overrides}
    epochs = params.pop("epochs")
    params.pop("progress", None)
    if alpha is None:
        share_in = float(training.labels.mean())
        alpha = share_in / max(1.0 - share_in, 1e-3)
    mlp, _ = train_monitor(
        training, "mlp", preset="paper", layout=layout, alpha=alpha, epochs=epochs, mlp_params=params, seed=seed
    )
    return mlp


def train_monitors(
    train_sets: Mapping[str, TraversePair],
    mlp_kwargs: Mapping[str, Any] | None = None,
    seed: int = SEED,
) -> TrainedMonitors:
    """Match every training pair, fuse them, and fit the MLP, the per-environment SVMs and N_P / N_R.

    Every monitor comes from :func:`vprfuse.integrity.train_monitor`, the library's one training entry point.

    Parameters
    ----------
    train_sets : dict of str to TraversePair
        Training pairs, keyed by a name whose first part is the environment (``"office-train-normal"``).
    mlp_kwargs : dict, optional
        Overrides of :data:`QUICK_MLP` and of the balance-derived ``alpha``.
    seed : int
        MLP seed.

    Returns
    -------
    TrainedMonitors
    """
    names = list(train_sets)
    pairs = [(s.reference, s.query, s.tolerance_m) for s in train_sets.values()]
    envs = [environment(n) for n in names]
    ts = training_set(pairs, environments=envs, layouts=LAYOUTS)
    kwargs = dict(mlp_kwargs or {})
    alpha = kwargs.pop("alpha", None)
    mlp = quick_mlp(ts, "192", alpha, seed=kwargs.pop("seed", seed), **kwargs)
    svm = {}
    for env in dict.fromkeys(envs):
        rows = [i for i, e in enumerate(envs) if e == env]
        svm[env], _ = train_monitor(ts.subset(rows), "svm", progress=False)
    _, report = train_monitor(ts, "np", reference=mlp, progress=False)
    groups = np.concatenate([np.full(len(p.labels), n) for n, p in zip(names, ts.per_pair, strict=True)])
    features = {k: ts.features(k) for k in LAYOUTS}
    per_pair = dict(zip(names, ts.per_pair, strict=True))
    return TrainedMonitors(mlp, svm, report.naive, features, ts.labels, groups, per_pair, ts)


def operating_point(accepted: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Accepted share, precision, recall (the usual TP / all in tolerance) and accuracy of accepting ``accepted``.

    A view of :func:`vprfuse.integrity.acceptance_metrics` with the notebooks' column names.
    """
    m = acceptance_metrics(accepted, labels)
    return {
        "accepted": m["accepted_fraction"],
        "precision": m["precision"],
        "recall": m["recall"],
        "accuracy": m["accuracy"],
    }
