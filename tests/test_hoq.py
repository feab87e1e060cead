"""History-of-Queries reference localizer: docs/paper.md §6.11's worked toy, a brute-force cross-check, edge cases."""

from __future__ import annotations

import numpy as np
import pytest

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.hoq import (
    first_decision_index,
    hoq_reference,
    hoq_reference_loop,
    hoq_windows,
    localize_hoq_reference,
    nearest_value_index,
)
from vprfuse.fusion.core.observations import VPRObservations


def _toy(reference_examples: dict) -> dict:
    toy = reference_examples["hoq_toy"]
    n_q = len(toy["match_index"])
    return {
        "odometer_m": 0.102 * np.arange(n_q),  # "x = 0.102 i", a straight line
        "ref_arclength_m": 0.1 * np.arange(101),  # "x = 0.1 j, j = 0..100"
        "match_index": np.array(toy["match_index"]),
        "match_distance": np.array(toy["match_distance"]),
        "true_index": np.array(toy["true_index"]),
        "toy": toy,
    }


@pytest.mark.parametrize(
    ("accept_key", "err_key", "idx_key"),
    [
        ("accepted_baseline", "baseline_error_m", "baseline_est_ref_index"),
        ("accepted_verified", "verified_error_m", "verified_est_ref_index"),
    ],
)
def test_hoq_toy_reproduced(reference_examples: dict, accept_key: str, err_key: str, idx_key: str) -> None:
    t = _toy(reference_examples)
    toy = t["toy"]
    j = toy["decision_index"]
    assert hoq_windows(t["odometer_m"], 1.5)[j] == toy["window_start"]
    accepted = np.array(toy[accept_key])
    w, s_ref = t["odometer_m"], t["ref_arclength_m"]
    est = hoq_reference(w, t["match_index"], t["match_distance"], accepted, s_ref, 1.5, 0.0)
    assert est[j] == toy[idx_key]
    assert abs(s_ref[t["true_index"][j]] - s_ref[est[j]]) == pytest.approx(toy[err_key], abs=1e-9)


def test_hoq_toy_all_rejected_gives_no_estimate(reference_examples: dict) -> None:
    t = _toy(reference_examples)
    n = len(t["odometer_m"])
    est = hoq_reference(
        t["odometer_m"], t["match_index"], t["match_distance"], np.zeros(n, bool), t["ref_arclength_m"], 1.5, 0.0
    )
    assert np.all(est == -1)


def test_default_start_skips_first_ten_metres() -> None:
    w = 0.05 * np.arange(400)  # 20 m at 5 cm per frame
    s_ref = 0.05 * np.arange(400)
    m = np.arange(400)
    est = hoq_reference(w, m, np.full(400, 0.5), np.ones(400, bool), s_ref)
    j0 = first_decision_index(w, 1.5, 10.0)
    assert j0 == 201  # nearest frame to 10 m is 200; decisions start one after
    assert np.all(est[:j0] == -1) and np.all(est[j0:] >= 0)
    # correct matches on a straight line at equal spacing: the estimate is the frame itself
    np.testing.assert_array_equal(est[j0:], m[j0:])


def test_window_spans_at_least_history() -> None:
    rng = np.random.default_rng(3)
    w = np.concatenate([[0.0], np.cumsum(rng.uniform(0.0, 0.2, 499))])
    s = hoq_windows(w, 1.5)
    assert np.all(np.diff(s) >= 0) and np.all(s <= np.arange(500))
    ok = w >= 1.5
    assert np.all(w[ok] - w[s[ok]] >= 1.5)
    # where the decrement ran (start before the nearest-frame guess), one frame later would not span the history
    moved = ok & (s < nearest_value_index(w, w - 1.5))
    assert moved.any()
    assert np.all(w[moved] - w[s[moved] + 1] < 1.5)


def _random_case(rng: np.random.Generator) -> tuple:
    n = int(rng.integers(30, 250))
    n_ref = int(rng.integers(20, 300))
    steps = rng.choice([0.0, 0.05, 0.1, 0.102, 0.25], size=n - 1, p=[0.15, 0.3, 0.25, 0.2, 0.1])
    w = np.concatenate([[0.0], np.cumsum(steps)])
    ref_steps = rng.choice([0.0, 0.05, 0.1, 0.3], size=n_ref - 1, p=[0.1, 0.5, 0.3, 0.1])
    s_ref = np.concatenate([[0.0], np.cumsum(ref_steps)])
    m = rng.integers(0, n_ref, n)
    d = rng.choice([0.3, 0.4, 0.5, 0.6], size=n)  # few values: many ties in the window argmin
    a = rng.random(n) < rng.uniform(0.05, 0.9)
    history = float(rng.choice([0.5, 1.0, 1.5, 3.0]))
    start = float(rng.choice([0.0, 1.0, 5.0, 10.0]))
    return w, m, d, a, s_ref, history, start


def test_matches_brute_force_loop_on_random_decisions() -> None:
    rng = np.random.default_rng(20240611)
    decisions = estimates = 0
    for _ in range(80):
        w, m, d, a, s_ref, history, start = _random_case(rng)
        fast = hoq_reference(w, m, d, a, s_ref, history, start)
        slow = hoq_reference_loop(w, m, d, a, s_ref, history, start)
        np.testing.assert_array_equal(fast, slow)
        j0 = first_decision_index(w, history, start)
        decisions += max(len(w) - j0, 0)
        estimates += int((fast >= 0).sum())
    assert decisions >= 1000 and estimates >= 500 and estimates < decisions


def test_nearest_value_index_matches_argmin_with_repeats() -> None:
    rng = np.random.default_rng(7)
    v = np.sort(rng.choice(np.arange(0.0, 5.0, 0.25), size=60))
    t = rng.uniform(-1.0, 6.0, 500)
    t[:40] = v[:40] + 0.125  # exact midpoints: ties between neighbours
    expected = np.array([np.argmin(np.abs(v - x)) for x in t])
    np.testing.assert_array_equal(nearest_value_index(v, t), expected)


def test_rejected_best_match_is_skipped() -> None:
    w = 0.1 * np.arange(150)
    s_ref = 0.1 * np.arange(300)
    m = np.arange(150) + 10
    d = np.full(150, 0.6)
    d[140] = 0.1  # the best match of the last windows
    a = np.ones(150, bool)
    base = hoq_reference(w, m, d, a, s_ref)
    a[140] = False
    verified = hoq_reference(w, m, d, a, s_ref)
    j = 145
    assert base[j] == m[140] + 5  # 0.5 m of odometry on from query 140
    # with 140 rejected, the first 0.6 in the window [130, 145] wins: frame 130 projected 1.5 m on
    assert hoq_windows(w)[j] == 130
    assert verified[j] == m[130] + 15


def test_projection_clamps_at_reference_end() -> None:
    w = 0.1 * np.arange(200)
    s_ref = 0.1 * np.arange(50)
    m = np.full(200, 49)
    est = hoq_reference(w, m, np.full(200, 0.5), np.ones(200, bool), s_ref)
    assert np.all(est[est >= 0] == 49)  # no wrap-around past the end


def test_localize_hoq_reference_estimate() -> None:
    n = 300
    x = 0.05 * np.arange(n)
    ref = np.column_stack([x, np.zeros(n), np.zeros(n)])
    obs = VPRObservations(
        times_s=0.1 * np.arange(n),
        odom_xyyaw=np.column_stack([x, np.zeros(n), np.zeros(n)]),
        match_index=np.arange(n),
        match_distance=np.full(n, 0.5),
        ref_xyyaw=ref,
        tolerance_m=0.5,
        verdicts={"monitor": np.arange(n) % 2 == 0},
        gt_xyyaw=ref,
    )
    est = localize_hoq_reference(obs, gate="monitor", start_m=5.0)
    assert est.ref_index is not None and est.ref_index.shape == (n,)
    assert np.array_equal(est.localized, est.ref_index >= 0)
    assert np.all(np.isnan(est.xyyaw[~est.localized]))
    np.testing.assert_allclose(est.xyyaw[est.localized], ref[est.ref_index[est.localized]])
    assert est.localized.sum() == n - first_decision_index(obs.odometer_m, 1.5, 5.0)
    assert est.info["gate"] == "monitor" and est.policy == "hoq-monitor"
    with pytest.raises(VprfuseError, match="gate"):
        localize_hoq_reference(obs, gate="svm")


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("match_index", np.arange(10) + 100, "match_index"),
        ("match_distance", np.full(10, np.nan), "match_distance"),
        ("accepted", np.ones(10), "accepted"),
        ("odometer_m", np.arange(10)[::-1] * 1.0, "odometer_m"),
        ("history_m", 0.0, "history_m"),
        ("match_index", np.arange(9), "length 9"),
    ],
)
def test_bad_input_raises_input_error(field: str, value: object, pattern: str) -> None:
    args = {
        "odometer_m": np.arange(10) * 1.0,
        "match_index": np.arange(10),
        "match_distance": np.full(10, 0.5),
        "accepted": np.ones(10, bool),
        "ref_arclength_m": np.arange(20) * 1.0,
        "history_m": 1.5,
        "start_m": 2.0,
    }
    args[field] = value
    with pytest.raises(VprfuseError, match=pattern):
        hoq_reference(**args)
