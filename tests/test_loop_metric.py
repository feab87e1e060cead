"""Along-track error on closed loops and on references that revisit places: it agrees with APE at the seam."""

from __future__ import annotations

import numpy as np
import pytest

from vprfuse.datasets.synthetic import make_route
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.evaluation.compare import run_policy
from vprfuse.fusion.evaluation.metrics import (
    along_track_error_index_m,
    along_track_error_m,
    along_track_from_arclength_m,
    arc_difference_m,
    evaluate,
    nearest_index,
    project_to_path,
    route_period_m,
    track_errors,
)


def _loop_observations(seed: int = 0, length_m: float = 60.0) -> tuple[VPRObservations, float]:
    """A synthetic closed route; the reference drives it once from arc 0 (stopping 0.25 m short, as
    ``make_pair`` does) and the query from half way round, across the reference's start, to half way again."""
    route = make_route("office", seed=seed, length_m=length_m)
    s_ref = np.arange(0.0, length_m - 0.25, 0.25)
    ref_xy, ref_yaw = route.at(s_ref)
    s_q = np.arange(0.5 * length_m, 1.5 * length_m, 0.3)
    gt_xy, gt_yaw = route.at(s_q)
    gt = np.column_stack([gt_xy, gt_yaw])
    ref = np.column_stack([ref_xy, ref_yaw])
    match = nearest_index(gt, ref)  # every match correct: the oracle accepts every frame
    obs = VPRObservations(
        times_s=np.arange(len(s_q)) * 0.6,
        odom_xyyaw=gt - gt[0] * [1, 1, 0],
        match_index=match,
        match_distance=np.full(len(s_q), 0.4),
        ref_xyyaw=ref,
        tolerance_m=1.0,
        verdicts={"oracle": np.ones(len(s_q), dtype=bool)},
        gt_xyyaw=gt,
    )
    return obs, length_m


def test_the_reference_of_a_synthetic_world_is_a_closed_route() -> None:
    obs, length = _loop_observations()
    assert route_period_m(obs.ref_xyyaw) == pytest.approx(length, abs=0.05)
    assert route_period_m(obs.ref_xyyaw[: len(obs.ref_xyyaw) // 2]) is None  # half a loop is open
    np.testing.assert_allclose(arc_difference_m([0.5, 59.5, 30.0], [59.5, 0.5, 0.0], 60.0), [1.0, 1.0, 30.0])


@pytest.mark.parametrize("seed", [0, 1])
def test_small_errors_read_small_along_track_across_the_seam(seed: int) -> None:
    obs, length = _loop_observations(seed)
    rng = np.random.default_rng(seed)
    xy = obs.gt_xyyaw[:, :2] + rng.normal(0.0, 0.3, size=(len(obs), 2))
    along, cross = track_errors(xy, obs.gt_xyyaw, obs.ref_xyyaw)
    ape = np.hypot(*(xy - obs.gt_xyyaw[:, :2]).T)
    # the old definition (no wrap-around, nearest segment) charged about a loop at the seam
    s_est = project_to_path(xy, obs.ref_xyyaw).arclength_m
    s_gt = project_to_path(obs.gt_xyyaw, obs.ref_xyyaw).arclength_m
    assert np.max(np.abs(s_est - s_gt)) > 0.9 * length
    # the loop-aware one never exceeds the planar error by more than the route's curvature allows
    assert np.all(along <= ape + 0.05)
    assert np.all(np.abs(cross) <= ape + 0.25)  # the ground truth in the reference's 0.25 m closing gap is off it
    np.testing.assert_allclose(along_track_error_m(xy, obs.gt_xyyaw, obs.ref_xyyaw), along)
    # the arc-length form (a topometric filter's estimate) and the index form (HoQ's) wrap alike
    assert np.max(along_track_from_arclength_m(s_est, obs.gt_xyyaw, obs.ref_xyyaw)) < 1.5
    s_ref = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(obs.ref_xyyaw[:, :2], axis=0).T))])
    est_i, true_i = nearest_index(xy, obs.ref_xyyaw), nearest_index(obs.gt_xyyaw, obs.ref_xyyaw)
    idx = along_track_error_index_m(true_i, est_i, s_ref, route_period_m(obs.ref_xyyaw))
    assert np.max(idx) < 1.5 and np.max(along_track_error_index_m(true_i, est_i, s_ref)) > 0.9 * length


def test_a_localizer_on_a_loop_scores_along_track_like_ape() -> None:
    obs, _ = _loop_observations(0)
    r = run_policy(obs, "oracle", mode="smooth")
    m = r.metrics
    assert m["ape_max_m"] < 0.5
    assert m["along_track_max_m"] <= m["ape_max_m"] + 0.05
    est = Estimate(obs.times_s, obs.gt_xyyaw + [0.4, 0.0, 0.0], np.ones(len(obs), dtype=bool))
    e = evaluate(est, obs, start_m=3.0)
    assert e["along_track_max_m"] <= 0.45 and e["ape_max_m"] == pytest.approx(0.4)


def test_a_reference_that_revisits_a_place_scores_the_nearest_pass() -> None:
    """Two laps of one loop, the second 0.4 m to the side: an estimate at the right place is not charged a lap."""
    route = make_route("campus", seed=3, length_m=80.0)
    s = np.arange(0.0, 80.0, 0.25)
    xy, yaw = route.at(s)
    normal = np.column_stack([-np.sin(yaw), np.cos(yaw)])
    ref = np.vstack([np.column_stack([xy, yaw]), np.column_stack([xy + 0.4 * normal, yaw])])[:-4]
    # the query drives the second lap; its estimate is off by 0.3 m towards the first lap
    gt = np.column_stack([xy + 0.4 * normal, yaw])[10:-10]
    est = gt[:, :2] - 0.3 * normal[10:-10]
    along, cross = track_errors(est, gt, ref)
    assert np.max(along) < 0.3 and np.max(np.abs(cross)) < 0.35
    nearest_only = np.abs(project_to_path(est, ref).arclength_m - project_to_path(gt, ref).arclength_m)
    assert np.median(nearest_only) > 70.0  # nearest segment: the other lap
