"""Metrics: route projection, along-/cross-track error, APE, Exp-2 and fix precision/recalls by hand, TUM output."""

from __future__ import annotations

import numpy as np
import pytest
from evo.tools import file_interface

from vprfuse.app.outputs import write_tum
from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.hoq import localize_hoq_reference
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.evaluation.metrics import (
    EVALUATE_KEYS,
    WITHIN_3_SIGMA_EXPECTED,
    ape_statistics,
    evaluate,
    history_possible,
    nearest_index,
    project_to_path,
)


def _brute_projection(p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s_vert = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(v, axis=0), axis=1))])
    arc, dist = [], []
    for q in p:
        best = (np.inf, 0.0)
        for k in range(len(v) - 1):
            a, b = v[k], v[k + 1]
            L2 = float(np.dot(b - a, b - a))
            t = 0.0 if L2 == 0 else float(np.clip(np.dot(q - a, b - a) / L2, 0, 1))
            f = a + t * (b - a)
            d = float(np.linalg.norm(q - f))
            if d < best[0]:
                best = (d, s_vert[k] + t * np.sqrt(L2))
        dist.append(best[0])
        arc.append(best[1])
    return np.array(arc), np.array(dist)


def test_project_to_path_matches_brute_force() -> None:
    rng = np.random.default_rng(11)
    for _ in range(5):
        steps = rng.normal(size=(60, 2)) * rng.choice([0.0, 0.3, 1.5], size=(60, 1), p=[0.1, 0.7, 0.2])
        v = np.cumsum(steps, axis=0)
        p = v[rng.integers(0, 60, 80)] + rng.normal(scale=1.0, size=(80, 2))
        proj = project_to_path(p, v)
        arc, dist = _brute_projection(p, v)
        np.testing.assert_allclose(np.abs(proj.cross_track_m), dist, atol=1e-9)
        np.testing.assert_allclose(proj.arclength_m, arc, atol=1e-9)


def test_projection_on_l_shaped_route_signs() -> None:
    route = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts = np.array([[5.0, 0.3], [10.4, 5.0], [-2.0, 0.0], [12.0, 13.0]])
    proj = project_to_path(pts, route)
    np.testing.assert_allclose(proj.arclength_m, [5.0, 15.0, 0.0, 20.0])
    # left of the direction of travel is positive: +y on the first leg, -x on the second
    np.testing.assert_allclose(proj.cross_track_m[:2], [0.3, -0.4])
    np.testing.assert_allclose(np.abs(proj.cross_track_m[2:]), [2.0, np.hypot(2, 3)])


def test_nearest_index_first_on_ties() -> None:
    rng = np.random.default_rng(2)
    ref = np.round(rng.uniform(0, 5, size=(200, 2)), 1)
    ref[100:110] = ref[50]  # exact duplicates: the first must win
    pts = np.vstack([np.round(rng.uniform(0, 5, size=(300, 2)), 1), ref[50:51]])
    expected = np.array([np.argmin(np.linalg.norm(ref - q, axis=1)) for q in pts])
    np.testing.assert_array_equal(nearest_index(pts, ref), expected)


def test_ape_and_fix_metrics_known_values() -> None:
    est = np.array([[0.0, 0.0], [3.0, 4.0], [np.nan, np.nan], [1.0, 0.0]])
    gt = np.zeros((4, 2))
    st = ape_statistics(est, gt)
    assert st["max"] == 5.0 and st["median"] == 1.0
    assert st["mean"] == pytest.approx(2.0) and st["rmse"] == pytest.approx(np.sqrt(26 / 3))


def test_history_possible_excludes_decision_frame() -> None:
    gt = np.array([0, 0, 1, 0, 0, 0], bool)
    starts = np.array([0, 0, 0, 1, 2, 3])
    # frame 2 is in tolerance, but [s, j) for j = 2 is {0, 1}; frames 3 and 4 see it, frame 5 does not
    np.testing.assert_array_equal(history_possible(gt, starts), [False, False, False, True, True, False])


def _line_observations(gate_reject: np.ndarray | None = None, gt_offset_y: float = 0.0) -> VPRObservations:
    """A straight 0.5 m-spaced route; queries 10..13 matched 20 m ahead with the lowest distances (see test)."""
    n_ref, n = 60, 40
    ref = np.column_stack([0.5 * np.arange(n_ref), np.zeros(n_ref), np.zeros(n_ref)])
    gt = np.column_stack([0.5 * np.arange(n), np.full(n, gt_offset_y), np.zeros(n)])
    m = np.arange(n)
    d = np.full(n, 0.5)
    m[10:14], d[10:14] = 50, 0.1
    verdicts = {}
    if gate_reject is not None:
        verdicts["monitor"] = ~gate_reject
    return VPRObservations(
        times_s=0.1 * np.arange(n),
        odom_xyyaw=gt.copy(),
        match_index=m,
        match_distance=d,
        ref_xyyaw=ref,
        tolerance_m=0.5,
        verdicts=verdicts,
        gt_xyyaw=gt,
    )


def test_experiment2_numbers_by_hand_baseline() -> None:
    obs = _line_observations()
    est = localize_hoq_reference(obs, gate="vpr", history_m=1.5, start_m=3.0)
    r = evaluate(est, obs, history_m=1.5, start_m=3.0, along_track="index")
    assert set(EVALUATE_KEYS) <= set(r)
    # decisions from frame 7 (nearest to 3 m is frame 6, plus one) to 39: 33 frames, all localized
    assert r["n_frames"] == 33 and r["localized_fraction"] == 1.0
    # history [j-3, j) holds only wrong matches for j = 13, 14: two false positives
    assert r["precision"] == pytest.approx(31 / 33) and r["recall"] == 1.0
    # windows touching queries 10..13 pick the first wrong match: 20 m for j = 10..13, then 19.5, 19, 18.5 m
    assert r["along_track_mean_m"] == pytest.approx((4 * 20 + 19.5 + 19 + 18.5) / 33)
    assert r["along_track_max_m"] == pytest.approx(20.0) and r["along_track_median_m"] == 0.0
    assert r["strict_precision"] == pytest.approx(26 / 33)
    assert r["ape_max_m"] == pytest.approx(20.0) and r["cross_track_mean_m"] == 0.0
    assert r["fix_precision"] == pytest.approx(29 / 33) and r["fix_recall"] == 1.0  # nothing rejected
    assert r["fix_query_recall"] == 1.0


def test_experiment2_numbers_by_hand_verified() -> None:
    reject = np.zeros(40, bool)
    reject[10:14] = True
    obs = _line_observations(gate_reject=reject)
    est = localize_hoq_reference(obs, gate="monitor", history_m=1.5, start_m=3.0)
    r = evaluate(est, obs, history_m=1.5, start_m=3.0, along_track="index")
    # only j = 13 sees no accepted match (window 10..13): a true negative; j = 14 localizes with no possible: FP
    assert r["n_localized"] == 32 and r["localized_fraction"] == pytest.approx(32 / 33)
    assert r["precision"] == pytest.approx(31 / 32) and r["recall"] == 1.0
    assert r["along_track_max_m"] == 0.0 and r["strict_precision"] == 1.0
    # the 4 rejected fixes are all wrong: every good fix is accepted (recall 1), but the authors' query recall
    # counts the 4 rejections as misses
    assert r["fix_precision"] == 1.0 and r["fix_recall"] == 1.0
    assert r["fix_query_recall"] == pytest.approx(29 / 33)


def test_polyline_form_agrees_on_a_straight_route_and_cross_track() -> None:
    obs = _line_observations(gt_offset_y=0.2)
    est = localize_hoq_reference(obs, gate="vpr", history_m=1.5, start_m=3.0)
    idx = evaluate(est, obs, start_m=3.0, along_track="index")
    shifted = Estimate(times_s=est.times_s, xyyaw=est.xyyaw + [0.0, -0.3, 0.0], localized=est.localized)
    poly = evaluate(shifted, obs, start_m=3.0)
    assert poly["along_track_mean_m"] == pytest.approx(idx["along_track_mean_m"])
    assert poly["cross_track_mean_m"] == pytest.approx(0.3)  # estimate 0.3 m right of the route
    assert idx["ape_median_m"] == pytest.approx(0.2) and poly["ape_median_m"] == pytest.approx(0.5)


def test_every_estimate_is_scored_on_the_polyline_by_default_as_compare_does() -> None:
    """An estimate with reference indices (HoQ, topo) was scored by index by default, a graph one on the polyline:
    two forms of one metric, depending on the policy."""
    obs = _line_observations()
    obs.gt_xyyaw[:, 0] += 0.2  # between two references: the forms differ
    est = localize_hoq_reference(obs, gate="vpr", history_m=1.5, start_m=3.0)
    default, poly = evaluate(est, obs, start_m=3.0), evaluate(est, obs, start_m=3.0, along_track="polyline")
    index = evaluate(est, obs, start_m=3.0, along_track="index")
    assert default["along_track_mean_m"] == poly["along_track_mean_m"] != index["along_track_mean_m"]
    assert evaluate(est, obs, start_m=3.0, along_track="auto")["along_track_mean_m"] == index["along_track_mean_m"]


def test_estimate_that_localizes_nothing() -> None:
    obs = _line_observations()
    n = len(obs)
    none = Estimate(times_s=obs.times_s, xyyaw=np.full((n, 3), np.nan), localized=np.zeros(n, bool))
    r = evaluate(none, obs, start_m=3.0)
    assert r["localized_fraction"] == 0.0 and r["recall"] == 0.0
    for key in ("along_track_mean_m", "ape_rmse_m", "cross_track_mean_m", "precision", "strict_precision"):
        assert np.isnan(r[key]), key


def test_evaluate_bad_input() -> None:
    obs = _line_observations()
    est = localize_hoq_reference(obs, gate="vpr", start_m=3.0)
    short = Estimate(times_s=est.times_s[:5], xyyaw=est.xyyaw[:5], localized=est.localized[:5])
    with pytest.raises(VprfuseError, match="40 rows"):
        evaluate(short, obs)
    with pytest.raises(VprfuseError, match="along_track"):
        evaluate(est, obs, along_track="sideways")
    obs.gt_xyyaw = None
    with pytest.raises(VprfuseError, match="gt_xyyaw"):
        evaluate(est, obs)


def test_write_tum_read_back_with_evo(tmp_path) -> None:
    n = 12
    yaw = np.linspace(-3.0, 3.0, n)
    xyyaw = np.column_stack([np.arange(n) * 0.5, np.arange(n) * -0.25, yaw])
    localized = np.ones(n, bool)
    localized[[0, 5]] = False
    xyyaw[5] = np.nan
    est = Estimate(times_s=1e9 + 0.1 * np.arange(n), xyyaw=xyyaw, localized=localized)
    path = write_tum(tmp_path / "out" / "est.tum", est)
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    traj = file_interface.read_tum_trajectory_file(str(path))
    keep = localized
    np.testing.assert_allclose(traj.timestamps, est.times_s[keep], atol=1e-6)
    np.testing.assert_allclose(traj.positions_xyz[:, :2], xyyaw[keep, :2], atol=1e-8)
    assert np.all(traj.positions_xyz[:, 2] == 0)
    wxyz = traj.orientations_quat_wxyz
    np.testing.assert_allclose(2 * np.arctan2(wxyz[:, 3], wxyz[:, 0]), yaw[keep], atol=1e-8)


def test_nearest_index_agrees_with_integrity_ground_truth() -> None:
    from vprfuse.integrity.matching import ground_truth

    rng = np.random.default_rng(5)
    ref = np.cumsum(rng.normal(scale=0.05, size=(500, 2)), axis=0)
    pts = ref[rng.integers(0, 500, 400)] + rng.normal(scale=0.3, size=(400, 2))
    gt = ground_truth(pts, ref, np.zeros(400, dtype=np.int64), 0.5)
    np.testing.assert_array_equal(nearest_index(pts, ref), gt.true_index)


def _noisy_estimate(obs: VPRObservations, sigma_true: float, sigma_reported: float | None, seed: int) -> Estimate:
    rng = np.random.default_rng(seed)
    xyyaw = obs.gt_xyyaw.copy()
    xyyaw[:, :2] += rng.normal(scale=sigma_true, size=(len(obs), 2))
    sig = None if sigma_reported is None else np.full(len(obs), sigma_reported)
    return Estimate(obs.times_s.copy(), xyyaw, np.ones(len(obs), bool), sig)


def test_within_3_sigma_is_099_for_an_honest_sigma_and_drops_when_over_confident() -> None:
    n = 20000
    gt = np.column_stack([0.1 * np.arange(n), np.zeros(n), np.zeros(n)])
    obs = VPRObservations(
        times_s=0.1 * np.arange(n),
        odom_xyyaw=gt.copy(),
        match_index=np.arange(n),
        match_distance=np.zeros(n),
        ref_xyyaw=gt.copy(),
        tolerance_m=0.5,
        gt_xyyaw=gt,
    )
    honest = evaluate(_noisy_estimate(obs, 0.4, 0.4, 0), obs, start_m=1.0)
    assert honest["within_3_sigma"] == pytest.approx(WITHIN_3_SIGMA_EXPECTED, abs=0.004)
    assert honest["position_sigma_median_m"] == pytest.approx(0.4)
    # claiming a quarter of the true spread: P(r <= 0.75 sigma) = 1 - exp(-0.75^2 / 2) = 0.245
    over = evaluate(_noisy_estimate(obs, 0.4, 0.1, 1), obs, start_m=1.0)
    assert over["within_3_sigma"] == pytest.approx(1 - np.exp(-0.28125), abs=0.01)
    none = evaluate(_noisy_estimate(obs, 0.4, None, 2), obs, start_m=1.0)
    assert np.isnan(none["within_3_sigma"]) and np.isnan(none["position_sigma_median_m"])
    with pytest.raises(VprfuseError, match="position_sigma_m"):
        bad = _noisy_estimate(obs, 0.4, 0.4, 3)
        bad.position_sigma_m = bad.position_sigma_m[:-1]
        evaluate(bad, obs)


def test_a_query_standing_still_cannot_be_scored() -> None:
    from vprfuse.fusion.evaluation.metrics import unscorable_reason

    assert unscorable_reason(np.zeros(600)) is not None  # every frame "nearest" to 10 m: index 1 would be scored
    assert unscorable_reason(np.linspace(0.0, 9.0, 90)) is not None
    assert unscorable_reason(np.linspace(0.0, 30.0, 300)) is None
