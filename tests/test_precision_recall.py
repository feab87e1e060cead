"""The one precision/recall module: both recalls by hand, the threshold sweep, AP, and its users agree with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vprfuse.integrity.precision_recall import (
    acceptance_metrics,
    average_precision,
    confusion,
    precision_recall_curve,
)


def test_confusion_and_both_recalls_by_hand():
    accepted = np.array([1, 1, 1, 0, 0, 0], bool)
    labels = np.array([1, 1, 0, 1, 0, 0])
    c = confusion(accepted, labels)
    assert (c.tp, c.fp, c.fn, c.tn) == (2, 1, 1, 2)
    assert c.precision == pytest.approx(2 / 3)
    assert c.recall == pytest.approx(2 / 3)  # 2 of the 3 in-tolerance matches accepted
    assert c.query_recall == pytest.approx(2 / 5)  # the authors': TP / (TP + all 3 rejected)
    m = acceptance_metrics(accepted, labels)
    assert m["accuracy"] == pytest.approx(4 / 6) and m["accepted_fraction"] == 0.5 and m["n_accepted"] == 3
    none = acceptance_metrics(np.zeros(3, bool), np.ones(3))
    assert math.isnan(none["precision"]) and none["recall"] == 0.0 and none["query_recall"] == 0.0
    all_in = acceptance_metrics(np.ones(4, bool), np.array([1, 0, 1, 0]))
    assert all_in["recall"] == 1.0 and all_in["query_recall"] == 1.0  # accept-all: both recalls are 1
    with pytest.raises(ValueError, match="same"):
        confusion(np.ones(3, bool), np.ones(4))


def test_curve_over_given_thresholds_counts_every_rejection_in_query_recall():
    d = np.array([0.1, 0.2, 0.3])
    y = np.array([1, 0, 0])
    c = precision_recall_curve(-d, y, -np.array([0.0, 0.15, 0.3]))  # accept d <= tau
    assert np.isnan(c.precision[0]) and c.query_recall[0] == 0.0  # nothing accepted
    assert c.precision[1] == 1.0 and c.query_recall[1] == pytest.approx(1 / 3) and c.recall[1] == 1.0
    assert c.precision[2] == pytest.approx(1 / 3) and c.query_recall[2] == 1.0
    closed = precision_recall_curve(-d, y, -np.array([0.3]), accept=np.array([False, True, True]))
    assert closed.precision[0] == 0.0 and closed.accepted_fraction[0] == pytest.approx(2 / 3)


def test_default_thresholds_are_the_distinct_scores_and_match_acceptance_metrics():
    rng = np.random.default_rng(0)
    s = np.round(rng.random(200), 2)  # ties on purpose
    y = (s + 0.3 * rng.normal(size=200) > 0.5).astype(int)
    c = precision_recall_curve(s, y)
    assert np.all(np.diff(c.thresholds) < 0) and np.array_equal(np.sort(c.thresholds), np.unique(s))
    for i in (0, 17, len(c.thresholds) - 1):
        m = acceptance_metrics(s >= c.thresholds[i], y)
        assert c.precision[i] == pytest.approx(m["precision"]) and c.recall[i] == pytest.approx(m["recall"])
        assert c.query_recall[i] == pytest.approx(m["query_recall"])


def test_average_precision_is_sklearns_and_nan_for_one_class():
    from sklearn.metrics import average_precision_score

    s = np.array([0.9, 0.8, 0.7, 0.2, 0.1])
    y = np.array([1, 0, 1, 1, 0])
    assert average_precision(s, y) == pytest.approx(average_precision_score(y, s))
    assert average_precision(s, y) == pytest.approx((1 + 2 / 3 + 3 / 4) / 3)  # by hand: P at each TP, averaged
    assert math.isnan(average_precision(s, np.ones(5)))
