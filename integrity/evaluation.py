"""Single-query verification on real VPR outputs: the monitors on VPR-Bench's SPEDTest.

For each technique, the queries are split (seeded) into a training and a test part. On the training part we fit
the distance-only MLP (layout ``"48"``, :func:`vprfuse.integrity.features.distance_features` of each query's distance
vector), the SVM (``[grad, va]``, :func:`vprfuse.integrity.features.svm_factors`) and the naive thresholds N_P / N_R
(calibrated against the MLP's in-sample verdicts, docs/paper.md §5). On the test part we report, for the matches each
method accepts: precision (share of accepted best matches that are correct), recall (share of the correct best
matches that are accepted) and accuracy (share of queries whose match is correctly accepted or rejected), beside
the baseline that accepts everything (precision = share correct, recall 1).

Recall here is the usual TP / (all correct best matches), so the baseline's recall is 1; the calibration of
N_P / N_R itself uses the authors' query recall (every rejection counts as a miss, docs/paper.md §5.2); both are
defined in :mod:`vprfuse.integrity.precision_recall`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from vprfuse.datasets.public import SpedTestScores, load_spedtest, spedtest_techniques
from vprfuse.errors import ConfigError, DataError
from vprfuse.fileio import atomic_file
from vprfuse.integrity.features import distance_features, svm_factors
from vprfuse.integrity.mlp import MLPMonitor
from vprfuse.integrity.precision_recall import acceptance_metrics
from vprfuse.integrity.svm import SVMMonitor
from vprfuse.integrity.thresholds import ThresholdMonitor, calibrate_naive_thresholds

#: Methods reported per technique, in table order.
METHODS = ("baseline", "mlp", "svm", "n_p", "n_r")

#: MLP settings for SPEDTest's ~300 training queries. The paper's lr 1e-5 for 50 epochs of batch 8 is ~1,900 Adam
#: steps here, too few to move the network far from its initialisation. Chosen on the training queries only (a 25 %
#: validation hold-out of each technique's training part, seed 0): with lr 1e-4 the validation loss, averaged over
#: the 10 techniques relative to epoch 0, is lowest near epoch 31 (0.48) and rises after (0.60 at 100); lr 1e-3
#: overfits within ~5 epochs. Hence lr 1e-4 and 30 epochs (~1,100 steps), training on the whole training part.
#: Batches are reshuffled each epoch ("shuffle"): SPEDTest queries are not a sequence, so the authors'
#: consecutive-batch scheme has nothing to preserve. alpha = 3 (the paper's NetVLAD value) for every technique;
#: other settings as the paper.
SPEDTEST_MLP: dict[str, Any] = {
    "layout": "48",
    "hidden": 128,
    "n_layers": 4,
    "dropout": 0.1,
    "alpha": 3.0,
    "lr": 1e-4,
    "batch_size": 8,
    "epochs": 30,
    "batching": "shuffle",
}


def split_queries(n_queries: int, train_fraction: float = 0.5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Seeded random split of query indices: (train, test), each sorted, int64.

    ``round(train_fraction * n_queries)`` queries train (at least one on each side).
    """
    if not 0.0 < train_fraction < 1.0:
        raise ConfigError(f"train_fraction: expected a share in (0, 1), got {train_fraction!r}")
    if n_queries < 2:
        raise DataError(f"n_queries: need at least 2 queries to split, got {n_queries}")
    n_train = min(max(1, round(train_fraction * n_queries)), n_queries - 1)
    perm = np.random.default_rng(seed).permutation(n_queries)
    return np.sort(perm[:n_train]), np.sort(perm[n_train:])


def evaluate_scores(
    scores: SpedTestScores,
    train_fraction: float = 0.5,
    seed: int = 0,
    mlp_params: dict[str, Any] | None = None,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Fit every monitor on one technique's training queries and score all methods on its test queries.

    Parameters
    ----------
    scores : SpedTestScores
        Distances (n_query, n_ref) and ground truth of one technique.
    train_fraction, seed : float, int
        Query split (:func:`split_queries`); ``seed`` also seeds the MLP.
    mlp_params : dict, optional
        Overrides of :data:`SPEDTEST_MLP` (e.g. ``{"epochs": 5}``).
    progress : bool
        Show the MLP's epoch bar.

    Returns
    -------
    list of dict
        One row per method of :data:`METHODS`: ``technique, method, precision, recall, accuracy,
        accepted_fraction, n_accepted, n_train, n_test, train_correct, test_correct`` and, for the thresholds,
        ``threshold_distance``, ``target_precision``, ``target_query_recall``.
    """
    labels = scores.labels
    best = scores.distances[np.arange(labels.size), scores.match_index]
    train, test = split_queries(labels.size, train_fraction, seed)
    feats = distance_features(scores.distances)
    factors = svm_factors(scores.distances)
    params = {**SPEDTEST_MLP, **(mlp_params or {}), "seed": seed, "progress": progress}
    mlp = MLPMonitor(**params).fit(feats[train], labels[train])
    svm = SVMMonitor().fit(factors[train], labels[train])
    cal = calibrate_naive_thresholds(best[train], labels[train], mlp.predict(feats[train]))
    thresholds = cal.monitors(strict=False)
    verdicts = {
        "baseline": np.ones(test.size, dtype=bool),
        "mlp": mlp.predict(feats[test]),
        "svm": svm.predict(factors[test]),
        "n_p": thresholds["n_p"].predict(best[test]),
        "n_r": thresholds["n_r"].predict(best[test]),
    }
    common = {
        "technique": scores.technique,
        "n_train": int(train.size),
        "n_test": int(test.size),
        "train_correct": float(labels[train].mean()),
        "test_correct": float(labels[test].mean()),
    }
    rows = []
    for method in METHODS:
        row = {**common, "method": method, **acceptance_metrics(verdicts[method], labels[test])}
        if method in ("n_p", "n_r"):
            mon: ThresholdMonitor = thresholds[method]
            row["threshold_distance"] = mon.threshold_distance
            row["target_precision"] = cal.target_precision
            row["target_query_recall"] = cal.target_query_recall
        rows.append(row)
    return rows


def evaluate_spedtest(
    techniques: Sequence[str] | None = None,
    train_fraction: float = 0.5,
    seed: int = 0,
    mlp_params: dict[str, Any] | None = None,
    root: Path | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """:func:`evaluate_scores` for each SPEDTest technique (default: all found under ``root``).

    Distances come from :func:`vprfuse.datasets.public.load_spedtest`, which maps each technique's similarity matrix
    affinely onto [0, 1] distances (``(s_max - s) / (s_max - s_min)``): rankings and relative spreads are kept.
    """
    available = spedtest_techniques(root)
    names = list(available if techniques is None else techniques)
    unknown = [t for t in names if t not in available]
    if unknown:
        raise ConfigError(f"techniques: unknown SPEDTest technique(s) {unknown}, expected some of {available}")
    rows: list[dict[str, Any]] = []
    for name in tqdm(names, desc="SPEDTest", unit="technique", disable=not progress):
        rows += evaluate_scores(load_spedtest(name, root), train_fraction, seed, mlp_params, progress=False)
    return rows


def _cell(rows: dict[str, dict[str, Any]], method: str) -> str:
    r = rows[method]
    return " / ".join("–" if math.isnan(r[k]) else f"{100 * r[k]:.1f}" for k in ("precision", "recall", "accuracy"))


def format_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The results as a markdown table: one line per technique, ``P / R / Acc`` in % per method, plus the mean."""
    by_tech: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        by_tech.setdefault(r["technique"], {})[r["method"]] = r
    head = "| technique | test queries | baseline P (share correct) | MLP P / R / Acc | SVM P / R / Acc "
    head += "| N_P P / R / Acc | N_R P / R / Acc |"
    lines = [head, "|" + "---|" * 7]
    for tech, per in by_tech.items():
        cells = [tech, str(per["baseline"]["n_test"]), f"{100 * per['baseline']['precision']:.1f}"]
        cells += [_cell(per, m) for m in METHODS[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    if len(by_tech) > 1:
        mean: dict[str, dict[str, Any]] = {}
        for m in METHODS:
            vals = [per[m] for per in by_tech.values()]
            mean[m] = {k: float(np.nanmean([v[k] for v in vals])) for k in ("precision", "recall", "accuracy")}
        cells = ["**mean**", "", f"{100 * mean['baseline']['precision']:.1f}"] + [_cell(mean, m) for m in METHODS[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _write_text(path: Path, text: str) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="")


def write_results(rows: Sequence[dict[str, Any]], out_dir: str | os.PathLike, settings: dict[str, Any]) -> list[Path]:
    """Write ``spedtest_eval.csv`` (one row per technique and method) and ``spedtest_eval.json`` (rows + settings).

    Both are written to a temporary name and renamed. Returns the two paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    csv_path, json_path = out / "spedtest_eval.csv", out / "spedtest_eval.json"
    _write_text(csv_path, buf.getvalue())
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
    _write_text(json_path, json.dumps({"settings": settings, "rows": clean}, indent=1) + "\n")
    return [csv_path, json_path]
