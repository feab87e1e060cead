"""SPEDTest evaluation of the monitors: structure and sanity on two real techniques."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from vprfuse.errors import VprfuseError
from vprfuse.integrity.evaluation import (
    METHODS,
    acceptance_metrics,
    evaluate_spedtest,
    format_markdown,
    split_queries,
    write_results,
)


def test_split_is_seeded_and_disjoint():
    a_train, a_test = split_queries(11, 0.5, seed=3)
    b_train, b_test = split_queries(11, 0.5, seed=3)
    assert np.array_equal(a_train, b_train) and np.array_equal(a_test, b_test)
    assert a_train.size == 6 and a_test.size == 5
    assert np.array_equal(np.sort(np.concatenate([a_train, a_test])), np.arange(11))
    assert not np.array_equal(split_queries(11, 0.5, seed=4)[0], a_train)
    with pytest.raises(VprfuseError, match="train_fraction"):
        split_queries(10, 1.0)


def test_acceptance_metrics_by_hand():
    m = acceptance_metrics(np.array([1, 1, 0, 0, 1], bool), np.array([1, 0, 1, 0, 1]))
    assert m["precision"] == pytest.approx(2 / 3) and m["recall"] == pytest.approx(2 / 3)
    assert m["accuracy"] == pytest.approx(3 / 5) and m["n_accepted"] == 3
    assert math.isnan(acceptance_metrics(np.zeros(3, bool), np.ones(3))["precision"])


def test_spedtest_evaluation_on_two_techniques(shared_data, tmp_path):
    techniques = ["NetVLAD", "HOG"]
    rows = evaluate_spedtest(techniques, seed=0, mlp_params={"epochs": 4}, root=shared_data, progress=False)
    assert [(r["technique"], r["method"]) for r in rows] == [(t, m) for t in techniques for m in METHODS]
    for r in rows:
        assert r["n_train"] + r["n_test"] == 607 and abs(r["n_train"] - r["n_test"]) <= 1
        for key in ("precision", "recall", "accuracy", "accepted_fraction"):
            assert math.isnan(r[key]) or 0.0 <= r[key] <= 1.0, (r["technique"], r["method"], key)
    for t in techniques:
        per = {r["method"]: r for r in rows if r["technique"] == t}
        base = per["baseline"]
        assert base["recall"] == 1.0 and base["accepted_fraction"] == 1.0
        assert base["precision"] == pytest.approx(base["test_correct"])
        assert base["accuracy"] == pytest.approx(base["precision"])
        assert not math.isnan(per["mlp"]["precision"])  # the MLP accepts something and its precision is reported
        assert per["n_p"]["threshold_distance"] <= 1.0 and per["n_r"]["target_query_recall"] > 0
    table = format_markdown(rows)
    assert table.count("\n") == 1 + 2 + 1 and "NetVLAD" in table and "**mean**" in table
    csv_path, json_path = write_results(rows, tmp_path / "out", {"seed": 0})
    with csv_path.open() as fh:
        assert len(list(csv.DictReader(fh))) == len(rows)
    data = json.loads(json_path.read_text())
    assert data["settings"] == {"seed": 0} and len(data["rows"]) == len(rows)
    with pytest.raises(VprfuseError, match="unknown SPEDTest technique"):
        evaluate_spedtest(["NoSuchNet"], root=shared_data, progress=False)
