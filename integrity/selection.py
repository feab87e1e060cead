"""Fitting the MLP monitor: the paper's exact configuration, or model selection, calibration and an operating point.

``preset="auto"`` (what :func:`vprfuse.integrity.training.train_monitor` does by default):

1. **Folds.** One per environment when every pair carries an environment tag and there are two or more; else one
   per pair; else two contiguous halves of the one pair.
2. **Candidates.** Every layout x alpha of :data:`AUTO_LAYOUTS` x :data:`AUTO_ALPHAS` (or those given) is trained
   once per fold on the other folds, for the largest of :data:`AUTO_EPOCHS`; the held-out rows are scored after each
   epoch in :data:`AUTO_EPOCHS` (a run of ``e`` epochs is the first ``e`` epochs of the longer run, so each epoch
   count is a candidate of its own at no extra cost).
3. **Choice.** The candidate of highest mean held-out average precision (AP of the ranking, the fold mean over folds
   with both classes) is refitted on every row.
4. **Calibration.** The chosen candidate's held-out scores fit a monotone map (:mod:`vprfuse.integrity.calibration`)
   that becomes ``predict_proba``; its held-out expected calibration error before and after is measured
   cross-fitted (the map applied to a fold is fitted on the other folds' scores).
5. **Operating point.** The threshold is the lowest that reaches ``target_precision`` on *every* held-out fold
   (the largest of the per-fold thresholds), each fold's in- and out-of-tolerance rows reweighted as if only
   ``min_inlier_share`` (default :data:`DEFAULT_MIN_INLIER_SHARE`) of its matches were in tolerance where it holds
   more: an environment that was not trained on, with fewer good matches, must still get the target.

6. **Self-calibration.** The monitor judges each log by a threshold re-fitted on that log's own scores, between the
   paper's 0.5 and the threshold of step 5 (:mod:`vprfuse.integrity.self_calibration`): the ranking transfers to a
   route it never saw, where the scores as a whole may sit lower than on the training routes.

Held-out scores come from networks trained without the scored environment, so the calibration and the threshold
describe the monitor on a world it has not seen, which is how it is used: more cautious than in-sample scores.
"""

from __future__ import annotations

import math
from itertools import product
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from vprfuse.errors import ConfigError, DataError
from vprfuse.integrity.calibration import (
    expected_calibration_error,
    fit_calibration,
    threshold_for_precision,
)
from vprfuse.integrity.mlp import MLPMonitor
from vprfuse.integrity.precision_recall import acceptance_metrics, average_precision
from vprfuse.integrity.report import TrainingReport

__all__ = [
    "AUTO_ALPHAS",
    "AUTO_EPOCHS",
    "AUTO_LAYOUTS",
    "AUTO_MLP",
    "DEFAULT_MIN_INLIER_SHARE",
    "DEFAULT_TARGET_PRECISION",
    "PAPER_MLP",
    "fit_mlp",
    "folds_of",
]

#: Layouts searched by default: the paper's two and vprfuse's odometry-consistency ones.
AUTO_LAYOUTS: tuple[str, ...] = ("192", "48", "48+odo", "odo")
#: Weights of out-of-tolerance samples (Eq. 1) searched by default.
AUTO_ALPHAS: tuple[float, ...] = (1.0, 4.0)
#: Epoch counts searched by default (one run of the largest per fold and candidate).
AUTO_EPOCHS: tuple[int, ...] = (3, 6, 12)
#: Optimiser settings of the search and of the final fit: ~170 Adam steps per epoch on 10k rows (the paper's batch
#: 8 at lr 1e-5 needs ~50k steps; these reach the same training loss in a few thousand).
AUTO_MLP: dict[str, Any] = {"lr": 1e-3, "batch_size": 64, "batching": "shuffle"}
#: The paper's configuration (MLPMonitor's defaults are the paper's; alpha 3 is its NetVLAD value).
PAPER_MLP: dict[str, Any] = {"layout": "192", "alpha": 3.0, "epochs": 50}
#: Precision of accepted matches the ``auto`` threshold must reach on every held-out fold.
DEFAULT_TARGET_PRECISION = 0.95
#: The operating point keeps its precision down to worlds where this share of the VPR matches is in tolerance
#: (the held-out folds are reweighted to it where they hold more). Precision falls with the share of good matches,
#: and a deployed world is often harder than the training ones; one in four covers the hardest data at hand
#: (docs/monitor.md).
DEFAULT_MIN_INLIER_SHARE = 0.25


def folds_of(ts: Any) -> tuple[np.ndarray, str]:
    """Fold id of each training row (shape (N,), int) and a description of the folds."""
    envs = ts.environments
    index = ts.pair_index
    if all(e is not None for e in envs) and len(set(envs)) >= 2:
        names = list(dict.fromkeys(envs))
        return np.array([names.index(envs[i]) for i in index]), f"leave one environment out ({', '.join(names)})"
    if len(ts.pairs) >= 2:
        return index.copy(), f"leave one pair out ({len(ts.pairs)} pairs)"
    n = index.size
    return (np.arange(n) >= n // 2).astype(np.int64), "two contiguous halves of the one pair"


def fit_mlp(
    ts: Any,
    preset: str = "auto",
    layouts: tuple[str, ...] | None = None,
    alphas: tuple[float, ...] | None = None,
    epochs: tuple[int, ...] | None = None,
    target_precision: float | None = None,
    calibration: str = "platt",
    min_inlier_share: float | None = None,
    mlp_params: dict[str, Any] | None = None,
    seed: int = 0,
    progress: bool = True,
    self_calibrate: bool | None = None,
) -> tuple[MLPMonitor, Any]:
    """Fit the MLP on a :class:`~vprfuse.integrity.training.TrainingSet` (see the module docstring).

    ``self_calibrate`` (``"auto"`` only; default on): step 6.

    Returns
    -------
    monitor : MLPMonitor
    report : TrainingReport
    """

    labels = ts.labels
    report = TrainingReport(kind="mlp", preset=preset, samples=int(labels.size), in_tolerance_share=labels.mean())
    extra = dict(mlp_params or {})
    for key in ("layout", "alpha", "epochs", "seed", "threshold"):
        if key in extra:
            raise ConfigError(f"training: give {key!r} as its own argument, not in mlp_params")
    from vprfuse.integrity.log_features import LOG_LAYOUTS  # the score-only layouts of matched logs

    for name in layouts or ():
        if name not in AUTO_LAYOUTS and name not in LOG_LAYOUTS:
            raise ConfigError(f"training: layout {name!r} is not an MLP layout; expected one of {AUTO_LAYOUTS}")
        if name not in ts.layouts:
            raise ConfigError(f"training: layout {name!r} was not computed for this training set")
    if preset == "paper":
        if target_precision is not None or min_inlier_share is not None or self_calibrate:
            raise ConfigError(
                "training: --target-precision, --min-inlier-share and self-calibration need the auto preset "
                "(the paper accepts at 0.5)"
            )
        params = dict(PAPER_MLP)
        for key, given in (("layout", layouts), ("alpha", alphas), ("epochs", epochs)):
            if given is not None:
                if len(given) != 1:
                    raise ConfigError(f"training: preset 'paper' takes one {key}, got {list(given)}")
                params[key] = given[0]
        monitor = MLPMonitor(**params, **extra, seed=seed, progress=progress)
        monitor.fit(ts.features(monitor.layout), labels, groups=ts.pair_index)
        report.chosen = {k: params[k] for k in ("layout", "alpha", "epochs")}
        return monitor, report

    target = DEFAULT_TARGET_PRECISION if target_precision is None else float(target_precision)
    if not 0.0 < target < 1.0:
        raise ConfigError(f"training: target precision must lie in (0, 1), got {target}")
    share = DEFAULT_MIN_INLIER_SHARE if min_inlier_share is None else float(min_inlier_share)
    if not 0.0 < share <= 1.0:
        raise ConfigError(f"training: minimum inlier share must lie in (0, 1], got {share}")
    layouts = layouts or tuple(name for name in AUTO_LAYOUTS if name in ts.layouts)
    alphas = tuple(float(a) for a in (alphas or AUTO_ALPHAS))
    epoch_list = tuple(sorted({int(e) for e in (epochs or AUTO_EPOCHS)}))
    if epoch_list[0] < 1:
        raise ConfigError(f"training: epochs must be positive, got {list(epoch_list)}")
    fold, report.folds = folds_of(ts)
    settings = {**AUTO_MLP, **extra}
    held_out = _cross_validate(ts, fold, layouts, alphas, epoch_list, settings, seed, progress)
    report.candidates, best = _score_candidates(held_out, labels, fold)
    chosen = report.candidates[best]
    report.chosen = {k: chosen[k] for k in ("layout", "alpha", "epochs")} | {"ap_mean": chosen["ap_mean"]}
    monitor = MLPMonitor(
        layout=chosen["layout"],
        alpha=chosen["alpha"],
        epochs=chosen["epochs"],
        **settings,
        seed=seed,
        progress=progress,
    )
    monitor.fit(ts.features(monitor.layout), labels)
    scores = held_out[(chosen["layout"], chosen["alpha"], chosen["epochs"])]
    have = np.isfinite(scores)  # rows of folds that could not be held out (their complement had one class) are NaN
    monitor.calibration_ = fit_calibration(scores[have], labels[have], calibration)
    report.calibration = _operating_point(monitor, scores, labels, fold, calibration, target, share)
    monitor.threshold = report.calibration["threshold"]
    monitor.self_calibrate = self_calibrate is not False
    report.calibration["self_calibrate"] = monitor.self_calibrate
    return monitor, report


def _cross_validate(
    ts: Any,
    fold: np.ndarray,
    layouts: tuple[str, ...],
    alphas: tuple[float, ...],
    epoch_list: tuple[int, ...],
    settings: dict[str, Any],
    seed: int,
    progress: bool,
) -> dict[tuple[str, float, int], np.ndarray]:
    """Held-out raw scores of every (layout, alpha, epochs) candidate, shape (N,) each."""
    labels = ts.labels
    n = labels.size
    folds = [f for f in np.unique(fold) if _both_classes(labels[fold != f])]
    if len(folds) < 2:
        raise DataError(
            f"training: model selection needs two folds to train on, each with both classes; "
            f"{len(np.unique(fold))} folds, {len(folds)} usable; give more pairs, or use --preset paper"
        )
    out = {(lay, a, e): np.full(n, np.nan) for lay, a, e in product(layouts, alphas, epoch_list)}
    features = {lay: ts.features(lay) for lay in layouts}  # each access concatenates every pair's rows
    jobs = list(product(layouts, alphas, folds))
    for lay, alpha, f in tqdm(jobs, desc="model selection", unit="fit", disable=not progress):
        X = features[lay]
        train, test = fold != f, fold == f

        def record(
            epoch: int, mon: MLPMonitor, key: tuple[str, float] = (lay, alpha), test=test, X_test=X[test]
        ) -> None:
            if epoch + 1 in epoch_list:
                out[(key[0], key[1], epoch + 1)][test] = mon.raw_proba(X_test)

        mon = MLPMonitor(layout=lay, alpha=alpha, epochs=epoch_list[-1], **settings, seed=seed, progress=False)
        mon.fit(X[train], labels[train], on_epoch=record)
    return out


def _score_candidates(
    held_out: dict[tuple[str, float, int], np.ndarray], labels: np.ndarray, fold: np.ndarray
) -> tuple[list[dict[str, Any]], int]:
    """Per-candidate held-out AP per fold and its mean; index of the best (first on ties)."""
    rows = []
    for (lay, alpha, ep), s in held_out.items():
        aps = []
        for f in np.unique(fold):
            keep = (fold == f) & np.isfinite(s)
            aps.append(average_precision(s[keep], labels[keep]) if keep.any() else math.nan)
        finite = [a for a in aps if math.isfinite(a)]
        rows.append(
            {
                "layout": lay,
                "alpha": alpha,
                "epochs": ep,
                "ap_folds": aps,
                "ap_mean": float(np.mean(finite)) if finite else math.nan,
            }
        )
    means = np.array([r["ap_mean"] for r in rows])
    if not np.isfinite(means).any():
        raise DataError("training: no held-out fold holds both classes, so no candidate can be scored")
    return rows, int(np.nanargmax(means))


def _operating_point(
    monitor: MLPMonitor,
    scores: np.ndarray,
    labels: np.ndarray,
    fold: np.ndarray,
    method: str,
    target: float,
    share: float,
) -> dict[str, Any]:
    """Cross-fitted ECE before/after calibration; the threshold reaching ``target`` on every held-out fold, each
    reweighted to an in-tolerance share of at most ``share``."""
    have = np.isfinite(scores)
    cross = np.full(scores.shape, np.nan)
    for f in np.unique(fold):
        rest = have & (fold != f)
        if _both_classes(labels[rest], 2):
            cross[have & (fold == f)] = fit_calibration(scores[rest], labels[rest], method)(scores[have & (fold == f)])
    assert monitor.calibration_ is not None  # fitted above
    calibrated = monitor.calibration_(np.where(have, scores, 0.0))
    per_fold, thresholds, reached = [], [], True
    for f in np.unique(fold):
        rows = have & (fold == f)
        if not rows.any():
            continue
        if not labels[rows].any():
            continue  # nothing to accept in this fold
        fold_share = min(share, float(labels[rows].mean()))
        op = threshold_for_precision(calibrated[rows], labels[rows], target, inlier_share=fold_share)
        thresholds.append(op.threshold)
        reached &= op.reached
        per_fold.append(
            {
                "fold": int(f),
                "inlier_share": float(labels[rows].mean()),
                "design_inlier_share": fold_share,
                "threshold": op.threshold,
                "precision_at_design_share": op.precision,
                "recall": op.recall,
            }
        )
    threshold = float(max(thresholds))
    m = acceptance_metrics(calibrated[have] >= threshold, labels[have])
    ok = np.isfinite(cross)
    return {
        "method": method,
        "ece_before": expected_calibration_error(scores[have], labels[have]),
        "ece_after": expected_calibration_error(cross[ok], labels[ok]) if ok.any() else math.nan,
        "target_precision": target,
        "min_inlier_share": share,
        "threshold": threshold,
        "reached": bool(reached),
        "held_out_precision": m["precision"],
        "held_out_recall": m["recall"],
        "per_fold": per_fold,
    }


def _both_classes(labels: np.ndarray, at_least: int = 1) -> bool:
    n_in = int(np.sum(labels))
    return min(n_in, labels.size - n_in) >= at_least
