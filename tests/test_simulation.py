"""The seeded synthetic-log generator used by the back-end tests and benchmarks: rates as asked, geometry, noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import vprfuse.fusion
from vprfuse.fusion.core import se2
from vprfuse.fusion.evaluation.simulation import (
    NP_THRESHOLD,
    NR_THRESHOLD,
    ODOMETRY_PRESETS,
    OUTLIER_ALONG_M,
    OUTLIER_MIN_M,
    SVM_RATES,
    SimulatedOdometry,
    simulate_log,
)


def _rates(accept: np.ndarray, label: np.ndarray) -> tuple[float, float]:
    tp = int((accept & label).sum())
    return tp / label.sum(), tp / accept.sum()


@pytest.mark.parametrize(
    ("n", "step_m", "outlier_fraction", "monitor"),
    [(1200, 0.25, 0.25, (0.9, 0.98)), (600, 0.5, 0.25, (0.9, 0.95)), (3000, 0.1, 0.4, (0.7, 0.99))],
)
def test_outlier_and_monitor_rates_are_as_asked(n, step_m, outlier_fraction, monitor) -> None:
    obs = simulate_log(n, step_m=step_m, outlier_fraction=outlier_fraction, monitor=monitor, seed=4)
    outlier, label = obs.metadata["outlier"], obs.verdicts["oracle"]
    assert outlier.sum() == round(outlier_fraction * n)
    np.testing.assert_array_equal(label, ~outlier)  # tolerance 1 m < 10 m: an outlier is out of tolerance
    n_in = int(label.sum())
    recall, precision = _rates(obs.verdicts["monitor"], label)
    assert abs(recall - monitor[0]) <= 0.5 / n_in  # rounding of the accepted count only
    n_acc = int(obs.verdicts["monitor"].sum())
    assert abs(precision - monitor[1]) <= 1.0 / n_acc
    svm_recall, svm_precision = _rates(obs.verdicts["svm"], label)
    assert abs(svm_recall - SVM_RATES[0]) <= 0.5 / n_in and abs(svm_precision - SVM_RATES[1]) <= 0.01
    # the probability is on the monitor's side of 0.5; the distance gates follow the distances
    np.testing.assert_array_equal(obs.probability >= 0.5, obs.verdicts["monitor"])
    np.testing.assert_array_equal(obs.verdicts["np"], obs.match_distance <= NP_THRESHOLD)
    np.testing.assert_array_equal(obs.verdicts["nr"], obs.match_distance <= NR_THRESHOLD)
    # correct matches are closer in descriptor space on average, so np is more precise than nr, which recalls more
    assert _rates(obs.verdicts["np"], label)[1] > _rates(obs.verdicts["nr"], label)[1]
    assert _rates(obs.verdicts["nr"], label)[0] > _rates(obs.verdicts["np"], label)[0]


def test_matches_true_places_and_gross_outliers() -> None:
    obs = simulate_log(2000, step_m=0.25, outlier_fraction=0.3, seed=7)
    ref, gt = obs.ref_xyyaw, obs.gt_xyyaw
    # true place over the whole reference (the generator searches a few places around the along-track position)
    true_idx = cKDTree(ref[:, :2]).query(gt[:, :2])[1]
    outlier = obs.metadata["outlier"]
    np.testing.assert_array_equal(obs.match_index[~outlier], true_idx[~outlier])
    far = np.linalg.norm(ref[obs.match_index[outlier], :2] - ref[true_idx[outlier], :2], axis=1)
    assert far.min() >= OUTLIER_MIN_M
    # along the route either way, round the reference (505 m, more than twice the farthest shift)
    gap = np.abs(obs.match_index[outlier] - true_idx[outlier])
    along_m = 0.25 * np.minimum(gap, len(ref) - gap)
    assert along_m.min() >= OUTLIER_ALONG_M[0] and along_m.max() <= OUTLIER_ALONG_M[1]
    assert along_m.max() > 0.9 * OUTLIER_ALONG_M[1] and np.median(along_m) > 50.0  # spread over the range
    # the query drives 5 cm beside the route; a correct fix is off by quantisation only, unbiased along the route
    err = ref[obs.match_index[~outlier], :2] - gt[~outlier, :2]
    heading = np.column_stack([np.cos(gt[~outlier, 2]), np.sin(gt[~outlier, 2])])
    along = np.sum(err * heading, axis=1)
    assert np.abs(along).max() <= 0.5 * 0.25 + 1e-3 and abs(along.mean()) < 0.02
    np.testing.assert_allclose(np.linalg.norm(err, axis=1).max(), 0.125, atol=0.03)
    assert obs.times_s[1] == pytest.approx(0.1)


def test_same_seed_same_log_and_seeds_differ() -> None:
    a, b, c = (simulate_log(500, seed=s) for s in (3, 3, 4))
    for name in ("odom_xyyaw", "match_index", "match_distance", "probability", "gt_xyyaw", "ref_xyyaw"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for k in a.verdicts:
        np.testing.assert_array_equal(a.verdicts[k], b.verdicts[k])
    assert not np.array_equal(a.odom_xyyaw, c.odom_xyyaw) and not np.array_equal(a.match_index, c.match_index)
    np.testing.assert_array_equal(a.gt_xyyaw, c.gt_xyyaw)  # the route is fixed; only the noise is drawn


def test_constant_odometry_noise_has_the_asked_sigma() -> None:
    obs = simulate_log(20_000, step_m=0.5, outlier_fraction=0.0, odometry="constant", seed=1)
    noise = se2.increments(obs.odom_xyyaw) - se2.increments(obs.gt_xyyaw)
    noise[:, 2] = se2.wrap_angle(noise[:, 2])
    np.testing.assert_allclose(noise.std(axis=0), ODOMETRY_PRESETS["constant"].sigma0, rtol=0.03)
    assert np.all(np.abs(noise.mean(axis=0)) < 3 * np.asarray(ODOMETRY_PRESETS["constant"].sigma0) / np.sqrt(20_000))


def test_noiseless_odometry_is_the_true_path_from_the_odometry_origin() -> None:
    """Wheel odometry is integrated by the synthetic worlds' own dead reckoning: exact without errors."""
    obs = simulate_log(600, step_m=0.25, odometry=SimulatedOdometry(), seed=3)
    np.testing.assert_allclose(obs.odom_xyyaw[0], (5.0, -3.0, 1.0))
    rel_odom = se2.between(obs.odom_xyyaw[0], obs.odom_xyyaw)
    rel_gt = se2.between(obs.gt_xyyaw[0], obs.gt_xyyaw)
    np.testing.assert_allclose(rel_odom[:, :2], rel_gt[:, :2], atol=1e-9)
    np.testing.assert_allclose(se2.wrap_angle(rel_odom[:, 2] - rel_gt[:, 2]), 0.0, atol=1e-12)


def test_drifting_odometry_has_its_scale_error_and_heading_bias() -> None:
    odo = SimulatedOdometry(sigma0=(0.001, 0.001, 0.0002), scale_error=0.01, yaw_bias_rad_per_m=0.002)
    obs = simulate_log(20_000, step_m=0.25, outlier_fraction=0.0, odometry=odo, seed=2)
    meas, true = se2.increments(obs.odom_xyyaw), se2.increments(obs.gt_xyyaw)
    d = np.hypot(true[:, 0], true[:, 1])
    assert np.sum(meas[:, 0]) / np.sum(true[:, 0]) == pytest.approx(1.01, abs=2e-4)
    assert np.sum(se2.wrap_angle(meas[:, 2] - true[:, 2])) / d.sum() == pytest.approx(0.002, abs=2e-5)
    # the preset drifts: dead reckoning from the true start ends tens of metres off after 300 m
    drift = simulate_log(1200, step_m=0.25, seed=0)
    dr = se2.compose(drift.gt_xyyaw[0], se2.between(drift.odom_xyyaw[0], drift.odom_xyyaw))
    assert np.linalg.norm(dr[-1, :2] - drift.gt_xyyaw[-1, :2]) > 10.0


def test_a_long_log_is_vectorised_and_valid() -> None:
    obs = simulate_log(100_000, step_m=0.1, seed=2)
    assert len(obs) == 100_000 and np.all(np.diff(obs.odometer_m) > 0)
    assert obs.metadata["outlier"].mean() == pytest.approx(0.25)


def test_bad_arguments_and_the_public_face() -> None:
    assert vprfuse.fusion.simulate_log is simulate_log
    for kwargs in (
        {"n_frames": 0},
        {"n_frames": 10, "step_m": 0.0},
        {"n_frames": 10, "outlier_fraction": 1.5},
        {"n_frames": 10, "monitor": (0.9, 0.0)},
        {"n_frames": 10, "odometry": "wobbly"},
    ):
        with pytest.raises(ValueError, match="simulate_log"):
            simulate_log(**kwargs)
    with pytest.raises(ValueError, match="too short"):
        simulate_log(10, outlier_fraction=0.5)  # 30 places of 0.25 m: none 10 m from another
    clean = simulate_log(10, outlier_fraction=0.0, monitor=(1.0, 1.0))
    assert clean.verdicts["oracle"].all() and clean.verdicts["monitor"].all()
