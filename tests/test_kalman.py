"""The EKF back end and its RTS smoother, on small seeded synthetic problems."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.config import EKFConfig, LocalizerConfig, OdometryNoise
from vprfuse.fusion.core.kalman import innovation_chi2, motion_jacobians
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.core.policies import POLICIES
from vprfuse.fusion.core.se2 import increments as odometry_increments
from vprfuse.fusion.core.se2 import wrap_angle
from vprfuse.fusion.evaluation.simulation import ODOMETRY_PRESETS, simulate_log

STEP_M = 0.5
# the per-step odometry noise of the simulation in docs/libraries.md §3.3 (along, lateral, yaw)
SIM_SIGMA = ODOMETRY_PRESETS["constant"].sigma0
SIM_CONFIG = LocalizerConfig(odometry=OdometryNoise(sigma0=SIM_SIGMA, sigma_per_m=(0.0, 0.0, 0.0)))
EKF_POLICIES = {name: p for name, p in POLICIES.items() if p.backend == "ekf"}


def localize_ekf(obs, policy="ekf-gated", smooth=False, config: LocalizerConfig | None = None):
    """An EKF policy through the one entry point; ``smooth`` picks its ``+rts`` form."""
    name = policy + "+rts" if smooth and isinstance(policy, str) and not policy.endswith("+rts") else policy
    return localize(obs, name, "smooth" if str(name).endswith("+rts") else "causal", config)


def make_problem(n: int = 600, seed: int = 0) -> VPRObservations:
    """The EKF tests' log: 0.5 m steps, constant per-step odometry noise (the localizer is told the true model,
    ``SIM_CONFIG``), 25 % gross outliers 20-400 places away, a monitor with recall 0.90 and precision 0.95."""
    return simulate_log(n, step_m=STEP_M, outlier_fraction=0.25, odometry="constant", monitor=(0.9, 0.95), seed=seed)


def position_errors(est, obs: VPRObservations) -> np.ndarray:
    m = est.localized
    return np.linalg.norm(est.xyyaw[m, :2] - obs.gt_xyyaw[m, :2], axis=1)


@pytest.fixture(scope="module")
def problem() -> VPRObservations:
    return make_problem()


def test_increments_match_gtsam_between(problem):
    u = odometry_increments(problem.odom_xyyaw)
    for k in (1, 17, 300, len(problem) - 1):
        a = gtsam.Pose2(*problem.odom_xyyaw[k - 1])
        b = gtsam.Pose2(*problem.odom_xyyaw[k])
        rel = a.between(b)
        np.testing.assert_allclose(u[k - 1], [rel.x(), rel.y(), rel.theta()], atol=1e-12)
        comp = a.compose(gtsam.Pose2(*u[k - 1]))
        nxt, _, _ = motion_jacobians(problem.odom_xyyaw[k - 1], u[k - 1])
        np.testing.assert_allclose(nxt, [comp.x(), comp.y(), comp.theta()], atol=1e-12)


def test_motion_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=3), rng.normal(size=3)
    _, F, G = motion_jacobians(x, u)
    eps = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        dfx = (motion_jacobians(x + e, u)[0] - motion_jacobians(x - e, u)[0]) / (2 * eps)
        dfu = (motion_jacobians(x, u + e)[0] - motion_jacobians(x, u - e)[0]) / (2 * eps)
        np.testing.assert_allclose(F[:, j], dfx, atol=1e-7)
        np.testing.assert_allclose(G[:, j], dfu, atol=1e-7)


def test_policy_registry_names():
    for base in ("ekf-ungated", "ekf-gated", "ekf-chi2", "ekf-gated+chi2", "ekf-oracle"):
        assert not EKF_POLICIES[base].rts and EKF_POLICIES[base].modes == {"causal"}
        smoothed = EKF_POLICIES[base + "+rts"]
        assert smoothed.rts and smoothed.modes == {"smooth"} and smoothed.gate == EKF_POLICIES[base].gate
    assert len(EKF_POLICIES) == 10


def test_gated_chi2_beats_ungated_on_mean_and_max(problem):
    ungated = position_errors(localize_ekf(problem, "ekf-ungated", config=SIM_CONFIG), problem)
    both = position_errors(localize_ekf(problem, "ekf-gated+chi2", config=SIM_CONFIG), problem)
    assert both.mean() < 0.5 * ungated.mean()
    assert both.max() < 0.5 * ungated.max()
    assert both.mean() < problem.tolerance_m


def test_each_gate_helps_and_counts_add_up(problem):
    errs = {}
    for name in ("ekf-ungated", "ekf-gated", "ekf-chi2", "ekf-gated+chi2"):
        est = localize_ekf(problem, name, config=SIM_CONFIG)
        errs[name] = position_errors(est, problem).mean()
        gates = est.info["gates"]
        verdict = EKF_POLICIES[name].verdict_key
        assert gates[verdict]["accepted"] + gates[verdict]["rejected"] == len(problem)
        if EKF_POLICIES[name].chi2:
            assert gates["chi2"]["accepted"] + gates["chi2"]["rejected"] == gates[verdict]["accepted"] - 1
            assert est.info["n_updates"] == gates["chi2"]["accepted"] + 1
        else:
            assert est.info["n_updates"] == gates[verdict]["accepted"]
        assert est.info["used_fix"].sum() == est.info["n_updates"]
    assert errs["ekf-gated"] < errs["ekf-ungated"]
    assert errs["ekf-chi2"] < errs["ekf-ungated"]


def test_rts_improves_the_filtered_error(problem):
    # With consistent fixes (chi-square gate, or the oracle) smoothing cuts the error. With the monitor gate alone
    # it need not: each false accept's pull is spread backwards too (on some seeds the error grows), so for
    # ekf-gated only the uncertainty is checked.
    for name, factor in (("ekf-gated+chi2", 0.8), ("ekf-oracle", 0.8), ("ekf-gated", None)):
        filt = localize_ekf(problem, name, config=SIM_CONFIG)
        smth = localize_ekf(problem, name, smooth=True, config=SIM_CONFIG)
        named = localize_ekf(problem, name + "+rts", config=SIM_CONFIG)
        assert smth.mode == "smooth" and filt.mode == "causal" and smth.policy == name + "+rts"
        np.testing.assert_array_equal(smth.xyyaw, named.xyyaw)
        if factor is not None:
            assert position_errors(smth, problem).mean() < factor * position_errors(filt, problem).mean()
        # the smoother uses more data, so its uncertainty is never larger
        assert np.all(smth.position_sigma_m[smth.localized] <= filt.position_sigma_m[filt.localized] + 1e-12)


def test_chi2_value_equals_filterpy_mahalanobis_after_update():
    rng = np.random.default_rng(7)
    for _ in range(5):
        A = rng.normal(size=(3, 3))
        P = A @ A.T + 0.1 * np.eye(3)
        x = rng.normal(size=3)
        z = x[:2] + rng.normal(size=2) * 2.0
        R = np.diag(rng.uniform(0.1, 1.0, size=2))
        d2, y, S = innovation_chi2(x, P, z, R)
        ekf = ExtendedKalmanFilter(dim_x=3, dim_z=2)
        ekf.x, ekf.P = x.copy(), P.copy()
        ekf.update(z, HJacobian=lambda s: np.eye(3)[:2], Hx=lambda s: s[:2], R=R)
        assert d2 == pytest.approx(ekf.mahalanobis**2, rel=1e-10)
        np.testing.assert_allclose(y, ekf.y, rtol=1e-12)
        np.testing.assert_allclose(S, ekf.S, rtol=1e-12)


def test_numpy_update_backend_equals_filterpy(problem):
    a = localize_ekf(problem, "ekf-gated+chi2+rts", config=SIM_CONFIG)
    b = localize_ekf(
        problem, "ekf-gated+chi2+rts", config=dataclasses.replace(SIM_CONFIG, ekf=EKFConfig(update_backend="numpy"))
    )
    np.testing.assert_allclose(a.xyyaw, b.xyyaw, atol=1e-9, equal_nan=True)
    np.testing.assert_array_equal(a.info["used_fix"], b.info["used_fix"])


def test_filter_is_causal(problem):
    k = 350
    base = localize_ekf(problem, "ekf-gated+chi2", config=SIM_CONFIG)
    rng = np.random.default_rng(11)
    odom = problem.odom_xyyaw.copy()
    odom[k + 1 :] += rng.normal(0.0, 3.0, size=odom[k + 1 :].shape)
    match = problem.match_index.copy()
    match[k + 1 :] = rng.integers(0, len(problem.ref_xyyaw), size=len(problem) - k - 1)
    verdicts = {name: v.copy() for name, v in problem.verdicts.items()}
    verdicts["monitor"][k + 1 :] = ~verdicts["monitor"][k + 1 :]
    changed = dataclasses.replace(problem, odom_xyyaw=odom, match_index=match, verdicts=verdicts)
    est = localize_ekf(changed, "ekf-gated+chi2", config=SIM_CONFIG)
    np.testing.assert_array_equal(est.xyyaw[: k + 1], base.xyyaw[: k + 1])
    np.testing.assert_array_equal(est.position_sigma_m[: k + 1], base.position_sigma_m[: k + 1])
    assert not np.allclose(est.xyyaw[k + 1 :], base.xyyaw[k + 1 :])
    # and the smoother is not causal: the same change moves its estimate before k
    s0 = localize_ekf(problem, "ekf-gated+chi2+rts", config=SIM_CONFIG)
    s1 = localize_ekf(changed, "ekf-gated+chi2+rts", config=SIM_CONFIG)
    assert not np.allclose(s0.xyyaw[k - 5 : k + 1], s1.xyyaw[k - 5 : k + 1])


def _linear_problem(n: int = 120, seed: int = 5) -> tuple[VPRObservations, EKFConfig]:
    """No translation in the odometry increments (only turning on the spot) and isotropic step noise: the EKF is then
    an exact linear KF on the position, a random walk observed by position fixes, with x and y decoupled."""
    rng = np.random.default_rng(seed)
    odom = np.zeros((n, 3))
    odom[:, 2] = wrap_angle(np.cumsum(rng.normal(0.0, 0.3, size=n)))
    ref = rng.normal(0.0, 5.0, size=(n, 3))
    has_fix = rng.random(n) < 0.4
    has_fix[:3] = [False, False, True]
    obs = VPRObservations(
        times_s=np.arange(n, dtype=float),
        odom_xyyaw=odom,
        match_index=np.arange(n),
        match_distance=np.zeros(n),
        ref_xyyaw=ref,
        tolerance_m=0.8,
        verdicts={"monitor": has_fix},
    )
    return obs, LocalizerConfig(odometry=OdometryNoise(sigma0=(0.3, 0.3, 0.01), sigma_per_m=(0.0, 0.0, 0.0)))


def test_rts_equals_batch_least_squares_on_a_linear_problem():
    obs, config = _linear_problem()
    est = localize_ekf(obs, "ekf-gated+rts", config=config)
    k0 = est.info["init_frame"]
    assert k0 == 2 and not est.localized[:2].any() and np.isnan(est.xyyaw[:2]).all()
    # batch weighted least squares over positions k0..n-1 (x and y decouple and share the same system)
    m = len(obs) - k0
    sx, sy = config.odometry.sigma0[0], config.odometry.sigma0[1]
    sf = obs.tolerance_m
    fixes = np.flatnonzero(obs.verdicts["monitor"][k0:])
    sol, var = [], []
    for axis, s_step in ((0, sx), (1, sy)):
        rows, rhs = [], []
        for j in fixes:
            r = np.zeros(m)
            r[j] = 1.0 / sf
            rows.append(r)
            rhs.append(obs.match_xyyaw[k0 + j, axis] / sf)
        for j in range(1, m):
            r = np.zeros(m)
            r[j], r[j - 1] = 1.0 / s_step, -1.0 / s_step
            rows.append(r)
            rhs.append(0.0)
        A, b = np.array(rows), np.array(rhs)
        sol.append(np.linalg.lstsq(A, b, rcond=None)[0])
        var.append(np.diag(np.linalg.inv(A.T @ A)))
    np.testing.assert_allclose(est.xyyaw[k0:, 0], sol[0], atol=1e-9)
    np.testing.assert_allclose(est.xyyaw[k0:, 1], sol[1], atol=1e-9)
    np.testing.assert_allclose(est.position_sigma_m[k0:] ** 2, 0.5 * (var[0] + var[1]), rtol=1e-9)
    # heading carries no information from the fixes: it is the reference yaw plus the odometry turns
    expect_yaw = wrap_angle(obs.match_xyyaw[k0, 2] + (obs.odom_xyyaw[k0:, 2] - obs.odom_xyyaw[k0, 2]))
    np.testing.assert_allclose(wrap_angle(est.xyyaw[k0:, 2] - expect_yaw), 0.0, atol=1e-9)


def test_filterpy_rts_agrees_without_control_but_not_with_odometry(problem):
    # without translation increments filterpy's KalmanFilter.rts_smoother is the same estimator on x, y
    obs, config = _linear_problem()
    est = localize_ekf(obs, "ekf-gated", config=config)
    k0 = est.info["init_frame"]
    ours = localize_ekf(obs, "ekf-gated+rts", config=config)
    kf = KalmanFilter(dim_x=3, dim_z=2)
    Fs = np.repeat(np.eye(3)[None], len(obs) - k0, axis=0)
    Qs = np.repeat(np.diag(np.asarray(config.odometry.sigma0) ** 2)[None], len(obs) - k0, axis=0)
    Ps = est.info["covariance"][k0:]
    xs_fp, _, _, _ = kf.rts_smoother(est.xyyaw[k0:].copy(), Ps, Fs, Qs)
    np.testing.assert_allclose(xs_fp[:, :2], ours.xyyaw[k0:, :2], atol=1e-9)
    # with odometry (control input B·u) filterpy's prior F·x ignores the motion: far off, ours is not
    filt = localize_ekf(problem, "ekf-oracle", config=SIM_CONFIG)
    smth = localize_ekf(problem, "ekf-oracle+rts", config=SIM_CONFIG)
    k0 = filt.info["init_frame"]
    u = odometry_increments(problem.odom_xyyaw)
    Fs = np.zeros((len(problem) - k0, 3, 3))
    for j, k in enumerate(range(k0, len(problem))):
        Fs[j] = motion_jacobians(filt.xyyaw[k - 1], u[k - 1])[1] if k > k0 else np.eye(3)
    Qs = np.repeat(np.diag(np.asarray(SIM_SIGMA) ** 2)[None], len(Fs), axis=0)
    Ps = filt.info["covariance"][k0:]
    xs_fp, _, _, _ = kf.rts_smoother(filt.xyyaw[k0:].copy(), Ps, Fs, Qs)
    err_fp = np.linalg.norm(xs_fp[:, :2] - problem.gt_xyyaw[k0:, :2], axis=1).mean()
    err_ours = position_errors(smth, problem).mean()
    assert err_ours < 0.5 * err_fp


def test_rts_close_to_gtsam_batch_map_on_the_nonlinear_problem(problem):
    """On the curvy route (nonlinear) EKF+RTS is one pass of linearisation; LM on the same factors is the MAP."""
    est = localize_ekf(problem, "ekf-oracle+rts", config=SIM_CONFIG)
    k0, used = est.info["init_frame"], est.info["used_fix"]
    X = gtsam.symbol_shorthand.X
    graph, init = gtsam.NonlinearFactorGraph(), gtsam.Values()
    sf, sh = est.info["fix_sigma_m"], SIM_CONFIG.ekf.init_heading_sigma_rad
    z = problem.match_xyyaw
    graph.add(gtsam.PriorFactorPose2(X(k0), gtsam.Pose2(*z[k0]), gtsam.noiseModel.Diagonal.Sigmas([sf, sf, sh])))
    step_model = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(SIM_SIGMA))
    fix_model = gtsam.noiseModel.Isotropic.Sigma(2, sf)
    u = odometry_increments(problem.odom_xyyaw)
    for k in range(k0, len(problem)):
        init.insert(X(k), gtsam.Pose2(*est.xyyaw[k]))
        if k > k0:
            graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), gtsam.Pose2(*u[k - 1]), step_model))
            if used[k]:
                graph.add(gtsam.PoseTranslationPrior2D(X(k), z[k, :2], fix_model))
    result = gtsam.LevenbergMarquardtOptimizer(graph, init, gtsam.LevenbergMarquardtParams()).optimize()
    xy = np.array([[result.atPose2(X(k)).x(), result.atPose2(X(k)).y()] for k in range(k0, len(problem))])
    diff = np.linalg.norm(xy - est.xyyaw[k0:, :2], axis=1)
    assert diff.mean() < 0.01 and diff.max() < 0.05


def test_all_rejected_log_is_not_localized_and_does_not_crash(problem):
    none = {"monitor": np.zeros(len(problem), dtype=bool)}
    obs = dataclasses.replace(problem, verdicts=none)
    for name in ("ekf-gated", "ekf-gated+chi2+rts"):
        est = localize_ekf(obs, name)
        assert not est.localized.any() and np.isnan(est.xyyaw).all() and np.isnan(est.position_sigma_m).all()
        assert est.info["init_frame"] == -1 and est.info["n_updates"] == 0
        assert est.info["gates"]["monitor"] == {"accepted": 0, "rejected": len(problem)}


def test_single_frame_and_late_first_fix(problem):
    one = VPRObservations(
        times_s=[0.0], odom_xyyaw=[[0.0, 0.0, 0.0]], match_index=[1], match_distance=[0.1],
        ref_xyyaw=[[0.0, 0.0, 0.0], [2.0, 3.0, 0.5]], tolerance_m=0.5,
    )  # fmt: skip
    est = localize_ekf(one, "ekf-ungated+rts")
    np.testing.assert_allclose(est.xyyaw[0], [2.0, 3.0, 0.5])
    assert est.position_sigma_m[0] == pytest.approx(0.5)
    late = problem.verdicts["monitor"].copy()
    late[:100] = False
    late_obs = dataclasses.replace(problem, verdicts={"monitor": late})
    est = localize_ekf(late_obs, "ekf-gated+chi2+rts", config=SIM_CONFIG)
    k0 = int(np.flatnonzero(late)[0])
    assert est.info["init_frame"] == k0
    assert not est.localized[:k0].any() and est.localized[k0:].all()
    assert np.isnan(est.xyyaw[:k0]).all() and np.isfinite(est.xyyaw[k0:]).all()


def test_bad_input_raises_input_error(problem):
    for bad in ("ekf-nonsense", "ekf-gated+rts+rts", 3):
        with pytest.raises(VprfuseError, match="policy"):
            localize_ekf(problem, bad)
    no_monitor = dataclasses.replace(problem, verdicts={})
    with pytest.raises(VprfuseError, match="monitor"):
        localize_ekf(no_monitor, "ekf-gated")
    localize_ekf(no_monitor, "ekf-chi2")  # needs no verdicts
    bad_configs = {
        "fix_sigma_m": LocalizerConfig(fix_sigma_m=-1.0),
        "sigma0": LocalizerConfig(odometry=OdometryNoise(sigma0=(0.1, -0.1, 0.0))),
        "covariance_mode": LocalizerConfig(odometry=OdometryNoise(covariance_mode="sometimes")),
        "chi2_probability": LocalizerConfig(ekf=EKFConfig(chi2_probability=1.5)),
        "lockout_rejections": LocalizerConfig(ekf=EKFConfig(lockout_rejections=-2)),
        "update_backend": LocalizerConfig(ekf=EKFConfig(update_backend="torch")),
    }
    for field, config in bad_configs.items():
        with pytest.raises(VprfuseError, match=field):
            localize_ekf(problem, config=config)


def test_chi2_threshold_is_the_99_percent_point():
    assert EKFConfig().chi2_threshold == pytest.approx(9.2103, abs=1e-4)
    assert EKFConfig().chi2_threshold == pytest.approx(-2.0 * np.log(0.01))


def test_lockout_guard_recovers_from_a_wrong_initial_fix(problem):
    # the first fix is a gross outlier 60 m away; the chi2 gate then rejects every good fix that follows
    match = problem.match_index.copy()
    match[0] = (match[0] + 120) % len(problem.ref_xyyaw)
    obs = dataclasses.replace(problem, match_index=match)
    locked = localize_ekf(obs, "ekf-chi2", config=dataclasses.replace(SIM_CONFIG, ekf=EKFConfig(lockout_rejections=0)))
    guarded = localize_ekf(obs, "ekf-chi2", config=SIM_CONFIG)
    e_locked, e_guarded = position_errors(locked, obs), position_errors(guarded, obs)
    assert locked.info["gates"]["chi2"]["accepted"] < 10  # locked out: nearly every fix rejected
    assert e_locked[-100:].mean() > 10.0
    assert guarded.info["lockout_frames"] and guarded.info["lockout_frames"][0] == SIM_CONFIG.ekf.lockout_rejections
    assert e_guarded[-300:].mean() < 0.5 and e_guarded[-300:].max() < problem.tolerance_m


def _body_rot(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((len(yaw), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    return rot


def test_odometry_covariance_modes_reproduce_the_noise_model(problem):
    n = len(problem)
    step = np.diag(np.asarray(SIM_SIGMA) ** 2)
    rot = _body_rot(problem.odom_xyyaw[:-1, 2])
    world_steps = rot @ step @ rot.transpose(0, 2, 1)
    cumulative = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(world_steps, axis=0)]) + np.eye(3) * 1e-4
    no_floor = OdometryNoise(sigma0=(0.0, 0.0, 0.0), sigma_per_m=(0.0, 0.0, 0.0))
    ref = localize_ekf(problem, "ekf-gated+chi2+rts", config=SIM_CONFIG)
    for mode, cov in (("auto", cumulative), ("cumulative", cumulative), ("per-step", np.repeat(step[None], n, 0))):
        obs = dataclasses.replace(problem, odom_covariance=cov)
        cfg = LocalizerConfig(odometry=dataclasses.replace(no_floor, covariance_mode=mode))
        est = localize_ekf(obs, "ekf-gated+chi2+rts", config=cfg)
        assert est.info["odom_noise"] == f"covariance:{'cumulative' if mode == 'auto' else mode}"
        np.testing.assert_allclose(est.xyyaw, ref.xyyaw, atol=1e-7, equal_nan=True)
    # a constant pose covariance (as many drivers publish) says nothing about drift: auto falls back to the model
    const = dataclasses.replace(problem, odom_covariance=np.repeat(np.diag([1e-3, 1e-3, 3e-2])[None], n, 0))
    est = localize_ekf(const, "ekf-gated+chi2", config=SIM_CONFIG)
    assert est.info["odom_noise"] == "model"
    np.testing.assert_array_equal(est.xyyaw, localize_ekf(problem, "ekf-gated+chi2", config=SIM_CONFIG).xyyaw)


def test_default_noise_grows_with_distance_travelled(problem):
    # same log, fixes only at the start: the position sigma grows faster when the same frames cover more distance
    few = np.zeros(len(problem), dtype=bool)
    few[:5] = True
    obs = dataclasses.replace(problem, verdicts={"monitor": few})
    slow = dataclasses.replace(obs, odom_xyyaw=problem.odom_xyyaw * [0.5, 0.5, 1.0])
    fast = localize_ekf(obs, "ekf-gated")
    s_fast, s_slow = fast.position_sigma_m, localize_ekf(slow, "ekf-gated").position_sigma_m
    # Without fixes the uncertainty grows at every step: the motion Jacobian is unimodular and Q > 0, so
    # det(F P F^T + Q) > det(P). (The position sigma alone may dip where the route turns back and the heading error
    # it carries cancels part of the earlier drift.)
    assert np.all(np.diff(np.linalg.det(fast.info["covariance"][5:])) > 0)
    assert s_fast[-1] > 10.0 * s_fast[5]
    assert s_fast[-1] > 1.5 * s_slow[-1]


def test_empty_log_is_refused_before_the_filter():
    with pytest.raises(VprfuseError, match="empty"):
        VPRObservations(
            times_s=np.zeros(0), odom_xyyaw=np.zeros((0, 3)), match_index=np.zeros(0, dtype=int),
            match_distance=np.zeros(0), ref_xyyaw=np.zeros((1, 3)), tolerance_m=1.0,
        )  # fmt: skip
