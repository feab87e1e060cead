"""The odometry bias state of the causal graph (``GraphConfig.odometry_bias``): its kinematics, its factor, and
what it does to a causal estimate on a log whose odometry errs by scale and heading rate."""

from __future__ import annotations

import logging

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, X

from vprfuse.errors import ConfigError, SolverError
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.batch import objective, odometry_base, solve_batch
from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig, OdometryNoise
from vprfuse.fusion.core.graph import _smooth_starts
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.odometry_bias import (
    bias_factor,
    corrected_odometry,
    corrected_relative,
    corrected_relative_jacobian,
)
from vprfuse.fusion.core.policies import get_policy
from vprfuse.fusion.core.problem import build_problem
from vprfuse.fusion.evaluation.metrics import evaluate
from vprfuse.fusion.evaluation.simulation import SimulatedOdometry, simulate_log, simulate_route_log

WITH_BIAS = LocalizerConfig(graph=GraphConfig(odometry_bias=True))


def _steps(seed: int = 0, n: int = 40) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.2, 1.0, n), rng.normal(0, 0.05, n), rng.normal(0, 0.1, n)])


def _composed(steps: np.ndarray) -> np.ndarray:
    pose, out = np.zeros((1, 3)), []
    for step in steps:
        pose = se2.compose(pose, step[None])
        out.append(pose[0])
    return np.array(out)


def test_corrected_odometry_is_the_composition_of_the_corrected_steps() -> None:
    steps = _steps()
    got = corrected_relative(steps, np.zeros(2))
    np.testing.assert_allclose(got[:, :2], _composed(steps)[:, :2], atol=1e-12)
    np.testing.assert_allclose(se2.wrap_angle(got[:, 2] - _composed(steps)[:, 2]), 0.0, atol=1e-12)
    s, h = 0.03, -0.01
    length = np.hypot(steps[:, 0], steps[:, 1])
    fixed = np.column_stack([(1 + s) * steps[:, :2], steps[:, 2] + h * length])
    np.testing.assert_allclose(corrected_relative(steps, np.array([s, h]))[:, :2], _composed(fixed)[:, :2], atol=1e-12)


def test_jacobian_of_the_corrected_position_matches_finite_differences() -> None:
    steps, b, eps = _steps(1), np.array([0.02, 0.004]), 1e-7
    j = corrected_relative_jacobian(steps, b)
    for k in range(2):
        d = np.zeros(2)
        d[k] = eps
        numeric = (corrected_relative(steps, b + d)[:, :2] - corrected_relative(steps, b - d)[:, :2]) / (2 * eps)
        np.testing.assert_allclose(j[:, :, k], numeric, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("n_steps", [1, 10])  # the batch graph's single step has a closed form of its own
def test_the_bias_factor_is_zero_on_its_own_prediction_and_its_jacobians_are_right(n_steps) -> None:
    steps, b = _steps(2, n_steps), np.array([0.01, -0.003])
    xa = gtsam.Pose2(3.0, -2.0, 0.7)
    xc = xa.compose(gtsam.Pose2(*corrected_relative(steps, b)[-1]))
    factor = bias_factor(4, 9, steps, gtsam.noiseModel.Isotropic.Sigma(3, 0.1))
    v = gtsam.Values()
    v.insert(X(4), xa)
    v.insert(X(9), xc)
    v.insert(B(4), b)
    assert factor.error(v) == pytest.approx(0.0, abs=1e-18)
    # linearised at a perturbed point, the factor predicts the error of a small step like the factor itself
    v2 = gtsam.Values()
    v2.insert(X(4), xa.retract(np.array([0.05, -0.02, 0.01])))
    v2.insert(X(9), xc.retract(np.array([-0.03, 0.04, -0.02])))
    v2.insert(B(4), b + np.array([0.004, 0.001]))
    lin = factor.linearize(v2)
    delta = gtsam.VectorValues()
    step = {X(4): np.array([1e-4, -2e-4, 1e-4]), X(9): np.array([2e-4, 1e-4, -1e-4]), B(4): np.array([1e-4, 5e-5])}
    for key, d in step.items():
        delta.insert(key, d)
    moved = gtsam.Values()
    moved.insert(X(4), v2.atPose2(X(4)).retract(step[X(4)]))
    moved.insert(X(9), v2.atPose2(X(9)).retract(step[X(9)]))
    moved.insert(B(4), v2.atPoint2(B(4)) + step[B(4)])
    assert lin.error(delta) == pytest.approx(factor.error(moved), rel=1e-3)


def test_corrected_odometry_steps_are_the_corrected_steps_of_their_bias_frames() -> None:
    rng = np.random.default_rng(3)
    odom = _composed(_steps(4, 30))
    frames, bias = np.array([5, 12, 20]), rng.normal(0, [0.02, 0.005], (3, 2))
    out = corrected_odometry(odom, frames, bias, 5)
    np.testing.assert_array_equal(out[:6], odom[:6])
    steps, fixed = se2.between(odom[5:-1], odom[6:]), se2.between(out[5:-1], out[6:])
    owner = np.searchsorted(frames, np.arange(5, 29), side="right") - 1
    for k, (step, b) in enumerate(zip(steps, bias[owner], strict=True)):
        np.testing.assert_allclose(fixed[k], corrected_relative(step[None], b)[0], atol=1e-9)


@pytest.fixture(scope="module")
def biased_log():
    """1.5 km at 1 m a step, the odometry 3 % long and turning 0.006 rad/m (0.34 deg/m) on its own."""
    odometry = SimulatedOdometry((0.002, 0.001, 0.0005), (0.02, 0.01, 0.01), 0.03, 0.006)
    return simulate_log(1500, step_m=1.0, outlier_fraction=0.25, odometry=odometry, seed=0)


def test_a_causal_estimate_that_knows_the_bias_follows_its_fixes_with_an_honest_sigma(biased_log) -> None:
    plain = evaluate(localize(biased_log, "oracle", "causal"), biased_log)
    est = localize(biased_log, "oracle", "causal", WITH_BIAS)
    biased = evaluate(est, biased_log)
    assert biased["along_track_mean_m"] < 0.5 * plain["along_track_mean_m"]
    assert biased["ape_rmse_m"] < 0.5 * plain["ape_rmse_m"]
    assert plain["within_3_sigma"] < 0.9 <= 0.95 <= biased["within_3_sigma"]
    # the estimate removes what the odometry adds: 1 / 1.03 - 1 of scale, -0.006 rad/m
    bias = est.info["odometry_bias"]
    assert bias["scale"] == pytest.approx(1 / 1.03 - 1, abs=0.005)
    assert bias["heading_rate_rad_per_m"] == pytest.approx(-0.006, abs=0.001)
    # smoothing takes the causal pass's bias as known: it starts from that pass and never ends above it
    smooth = localize(biased_log, "oracle", "smooth", WITH_BIAS)
    assert smooth.info["final_cost"] <= smooth.info["start_cost"]
    smoothed = evaluate(smooth, biased_log)["along_track_mean_m"]
    assert smoothed <= biased["along_track_mean_m"]
    assert smoothed < evaluate(localize(biased_log, "oracle", "smooth"), biased_log)["along_track_mean_m"]
    assert "odometry_bias" not in localize(biased_log, "oracle", "causal").info


def test_the_mixture_still_weighs_each_fix_at_arrival_with_the_bias_on(biased_log) -> None:
    """Review: the bias branch of the causal solver skipped ``soft``'s E-step (every weight 1, 6.4 m against 0.5 m)."""
    plain = localize(biased_log, "soft", "causal")
    biased = localize(biased_log, "soft", "causal", WITH_BIAS)
    assert biased.info["mean_inlier_weight"] < 0.95
    assert biased.info["mean_inlier_weight"] == pytest.approx(plain.info["mean_inlier_weight"], abs=0.05)
    assert evaluate(biased, biased_log)["along_track_mean_m"] <= evaluate(plain, biased_log)["along_track_mean_m"]


def test_every_smoothing_start_is_solved_under_the_one_odometry_model(biased_log) -> None:
    """Review: with ``init="auto"`` the dead-reckoning start was solved on the uncorrected odometry and its cost
    compared with the causal start's on the corrected one."""
    config = LocalizerConfig(graph=GraphConfig(odometry_bias=True, init="auto"))
    pb = build_problem(biased_log, get_policy("oracle"), config)
    starts, bias = _smooth_starts(pb, [])
    assert set(starts) == {"causal", "dead_reckoning"} and bias.shape == (len(pb.fix_frames), 2)
    assert np.any(bias[0] != 0.0)  # revised while in the window, not left at its prior
    est = localize(biased_log, "oracle", "smooth", config)
    assert est.info["odometry_bias_from"] == "causal pass"
    cost = objective(pb, odometry_base(pb, bias))
    for name, poses in starts.items():
        _, _, result, info = solve_batch(pb, poses, [], init_bias=bias)
        assert (
            est.info["final_costs"][name] == pytest.approx(cost.evaluate(result)) == pytest.approx(info["final_cost"])
        )


def test_topo_graph_estimates_the_bias_by_default_and_the_config_overrides_it() -> None:
    log = simulate_route_log(600, 60, k=16, seed=7)
    assert "odometry_bias" in localize(log, "topo+graph", "causal").info
    assert (
        "odometry_bias"
        not in localize(log, "topo+graph", "causal", LocalizerConfig(graph=GraphConfig(odometry_bias=False))).info
    )
    assert "odometry_bias" not in localize(log, "gated+cauchy", "causal").info
    assert "odometry_bias" in localize(log, "gated+cauchy", "causal", WITH_BIAS).info


def test_the_bias_state_survives_the_solver_recovery(caplog) -> None:
    """The same unsolvable problem as tests/test_solver_safety.py: the rebuilt smoother is seeded with the bias too."""
    log = simulate_route_log(600, 60, k=16, seed=7)
    noise = OdometryNoise(sigma0=(1e-12, 1e-12, 1e-12), sigma_per_m=(0.0, 0.0, 0.0))
    config = LocalizerConfig(odometry=noise, graph=GraphConfig(odometry_bias=True))
    with caplog.at_level(logging.WARNING, logger="vprfuse"), pytest.raises(SolverError, match="causal smoother"):
        localize(log, "gated", "causal", config)
    assert any("rebuilt the smoother" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize(
    "config, field",
    [
        (lambda: GraphConfig(odometry_bias="yes"), "odometry_bias"),
        (lambda: OdometryNoise(bias_sigma=(0.0, 0.01)), "bias_sigma"),
        (lambda: OdometryNoise(bias_walk=(0.001,)), "bias_walk"),
        (lambda: OdometryNoise(bias_walk=(0.001, float("nan"))), "bias_walk"),
    ],
)
def test_bad_bias_settings_name_their_field(config, field) -> None:
    with pytest.raises(ConfigError, match=field):
        config().validate()
