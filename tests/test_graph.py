"""The factor-graph back end on a seeded synthetic route with gross VPR outliers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vprfuse.errors import ConfigError, DataError, VprfuseError
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.config import GraphConfig, HoQConfig, LocalizerConfig, OdometryNoise
from vprfuse.fusion.core.hoq import hoq_reference
from vprfuse.fusion.core.hoq_graph import hoq_along_track, hoq_best_fix, hoq_subgraph
from vprfuse.fusion.core.localize import localize as localize_policy
from vprfuse.fusion.core.noise import relative_covariance, step_covariance
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy, available_policies
from vprfuse.fusion.evaluation.compare import solver_info
from vprfuse.fusion.evaluation.metrics import evaluate
from vprfuse.fusion.evaluation.simulation import simulate_log


def localize(
    obs: VPRObservations, policy: str | Policy, mode: str = "smooth", graph: GraphConfig | None = None, **config
) -> Estimate:
    """The localizer with graph settings ``graph`` and top-level LocalizerConfig fields ``config``."""
    return localize_policy(obs, policy, mode, LocalizerConfig(graph=graph or GraphConfig(), **config))


def synthetic_observations(n: int = 1200, seed: int = 0) -> VPRObservations:
    """The graph tests' log: 0.25 m steps, drifting odometry (scale error, heading bias), 25 % gross outliers, a
    monitor with recall 0.9 and precision 0.98 (about the 0.9 / 0.05 accept rates of docs/libraries.md §3.3)."""
    return simulate_log(n, step_m=0.25, outlier_fraction=0.25, odometry="drifting", monitor=(0.9, 0.98), seed=seed)


def position_errors(est: Estimate, obs: VPRObservations) -> np.ndarray:
    assert obs.gt_xyyaw is not None
    e = np.linalg.norm(est.xyyaw[:, :2] - obs.gt_xyyaw[:, :2], axis=1)
    return e[est.localized]


@pytest.fixture(scope="module")
def obs() -> VPRObservations:
    return synthetic_observations()


@pytest.fixture(scope="module")
def smooth_results(obs: VPRObservations) -> dict[str, Estimate]:
    names = ["ungated", "gated", "oracle", "soft", "soft:inflate", "gated+cauchy", "robust:cauchy", "robust:huber"]
    names += ["robust:dcs", "robust:gm", "robust:tukey", "svm", "np", "nr"]
    return {p: localize(obs, p, "smooth") for p in names}


def test_registry_lists_every_policy_family() -> None:
    names = available_policies()
    for p in ["ungated", "gated", "soft", "gnc", "gated+cauchy", "gated+gnc", "svm", "np", "nr", "oracle", "hoq"]:
        assert p in names
    for k in ["huber", "cauchy", "dcs", "gm", "tukey"]:
        assert f"robust:{k}" in names


def test_gated_beats_ungated_on_mean_and_max(obs: VPRObservations, smooth_results: dict[str, Estimate]) -> None:
    e_un = position_errors(smooth_results["ungated"], obs)
    e_g = position_errors(smooth_results["gated"], obs)
    assert e_g.mean() < 0.5 * e_un.mean()
    assert e_g.max() < e_un.max()
    # The plain gate's error comes from the monitor's few false accepts (Gaussian fixes, docs/libraries.md §3.3):
    # the same gate without them is within tolerance, and so is ``gated``, whose chi-square test drops them.
    clean = {**obs.verdicts, "monitor": obs.verdicts["monitor"] & obs.verdicts["oracle"]}
    e_clean = position_errors(localize(VPRObservations(**{**obs.__dict__, "verdicts": clean}), "gated:plain"), obs)
    e_plain = position_errors(localize(obs, "gated:plain"), obs)
    assert e_clean.mean() < 0.5 * obs.tolerance_m < e_plain.mean()
    assert e_g.mean() < 0.5 * obs.tolerance_m
    assert smooth_results["gated"].info["chi2_rejected"] > 0


@pytest.mark.parametrize("mode", ["smooth", "causal"])
def test_chi2_gate_drops_false_accepts_and_only_them(obs: VPRObservations, mode: str) -> None:
    # the wrong fixes the monitor accepts are the ones the chi-square test rejects: nearly all of them, few else
    est = localize(obs, "gated", mode)
    accepted = np.flatnonzero(obs.verdicts["monitor"])
    wrong = accepted[~obs.verdicts["oracle"][accepted]]
    assert len(wrong) >= 10
    assert 0.8 * len(wrong) <= est.info["chi2_rejected"] <= len(wrong) + 0.02 * len(accepted)
    if mode == "smooth":
        assert est.info["n_fixes"] == len(accepted) - est.info["chi2_rejected"]
    else:
        assert np.isin(est.info["chi2_rejected_frames"], wrong).mean() > 0.9


def test_metrics_record_what_the_chi2_test_did(obs: VPRObservations) -> None:
    for mode in ("smooth", "causal"):
        solver = solver_info(localize(obs, "gated", mode))
        assert solver["chi2_rejected"] > 0
        json.dumps(solver)  # metrics.json carries it: counts, not frame arrays
    assert "chi2_rejected" not in solver_info(localize(obs, "gated:plain"))


def test_smooth_mode_can_backfill_frames_before_the_anchor(obs: VPRObservations) -> None:
    # a gate that opens late: the smoothed frames before its first fix follow the odometry back from it
    late = {**obs.verdicts, "monitor": obs.verdicts["monitor"] & (np.arange(len(obs)) >= 300)}
    late_obs = VPRObservations(**{**obs.__dict__, "verdicts": late})
    est = localize(late_obs, "gated", graph=GraphConfig(backfill=True))
    off = localize(late_obs, "gated")  # off by default
    f0 = int(off.info["anchor_frame"])
    assert f0 >= 300 and est.localized.all() and not off.localized[:f0].any()
    np.testing.assert_allclose(est.xyyaw[f0:], off.xyyaw[f0:], atol=1e-9)
    e = position_errors(est, obs)
    sig = est.position_sigma_m
    # odometry with a scale and heading bias carried back 75 m: metres off at the start, within 3 sigma
    assert e[0] > 2.0 and np.all(e[:f0] <= 3.0 * sig[:f0])
    assert np.all(np.diff(sig[:f0]) <= 1e-9)  # the farther back from the anchor, the less certain
    assert sig[0] > 2 * sig[f0] and np.isfinite(sig).all()
    assert localize(late_obs, "gated", "causal").localized.sum() == len(obs) - f0


def test_robust_and_oracle_are_sane(obs: VPRObservations, smooth_results: dict[str, Estimate]) -> None:
    e_un = position_errors(smooth_results["ungated"], obs).mean()
    e_or = position_errors(smooth_results["oracle"], obs).mean()
    assert e_or < 0.5
    for p in ["robust:cauchy", "robust:dcs", "robust:gm", "robust:tukey", "gated+cauchy"]:
        e = position_errors(smooth_results[p], obs)
        assert np.all(np.isfinite(e)), p
        assert e.mean() < min(e_un, 1.0), p
    # Huber is not robust to gross outliers, but it must run and not be worse than plain Gaussian
    assert position_errors(smooth_results["robust:huber"], obs).mean() <= e_un * 1.05
    for p in ["svm", "np", "nr"]:
        assert np.all(np.isfinite(position_errors(smooth_results[p], obs))), p


def test_soft_mixture_and_inflation_both_beat_ungated(
    obs: VPRObservations, smooth_results: dict[str, Estimate]
) -> None:
    e_un = position_errors(smooth_results["ungated"], obs).mean()
    e_mix = position_errors(smooth_results["soft"], obs)
    e_inf = position_errors(smooth_results["soft:inflate"], obs)
    assert e_mix.mean() < 0.5 * e_un
    assert e_inf.mean() < e_un
    # the mixture drops far outliers instead of down-weighting them linearly
    assert e_mix.mean() <= e_inf.mean()
    assert smooth_results["soft"].info["em_iterations"] >= 1


def test_gnc_runs_and_flags_outliers() -> None:
    small = synthetic_observations(n=400, seed=3)
    est = localize(small, "gnc", "smooth")
    e = position_errors(est, small)
    e_un = position_errors(localize(small, "ungated", "smooth"), small)
    assert e.mean() < 0.5 * e_un.mean()
    n_out = int((~small.verdicts["oracle"]).sum())
    assert 0.5 * n_out <= est.info["gnc_outliers"] <= 2 * n_out + 5
    est2 = localize(small, "gated+gnc", "smooth")
    assert position_errors(est2, small).mean() < 0.5 * e_un.mean()
    with pytest.raises(VprfuseError, match="smooth"):
        localize(small, "gnc", "causal")


def test_position_sigma_is_finite_and_smaller_near_fixes(obs: VPRObservations) -> None:
    est = localize(obs, "gated", "smooth", GraphConfig(position_sigma="full"))
    sig = est.position_sigma_m
    assert sig is not None
    assert np.all(np.isfinite(sig[est.localized])) and np.all(sig[est.localized] > 0)
    sampled = localize(obs, "gated", "smooth").position_sigma_m
    assert sampled is not None
    loc = est.localized
    assert np.median(np.abs(sampled[loc] - sig[loc]) / sig[loc]) < 0.2
    causal = localize(obs, "gated", "causal").position_sigma_m
    assert causal is not None
    # a filter is never more certain than the smoother that also sees the future
    assert np.median(causal[loc] / sig[loc]) >= 1.0


def test_not_localized_before_first_accepted_fix(obs: VPRObservations) -> None:
    verdicts = dict(obs.verdicts)
    mon = verdicts["monitor"].copy()
    mon[:50] = False
    mon[50] = True
    verdicts["monitor"] = mon
    o = VPRObservations(**{**obs.__dict__, "verdicts": verdicts})
    for mode in ("smooth", "causal"):
        est = localize(o, "gated:plain", mode)  # no chi-square test: the anchor stays where it is put
        assert not est.localized[:50].any() and est.localized[50:].all()
        assert np.isnan(est.xyyaw[:50]).all() and np.isfinite(est.xyyaw[50:]).all()
        assert est.info["anchor_frame"] == 50


def test_all_rejected_log_is_not_localized(obs: VPRObservations) -> None:
    verdicts = {**obs.verdicts, "monitor": np.zeros(len(obs), dtype=bool)}
    o = VPRObservations(**{**obs.__dict__, "verdicts": verdicts})
    for p, mode in [("gated", "smooth"), ("gated", "causal"), ("gated+gnc", "smooth"), ("hoq", "causal")]:
        est = localize(o, p, mode)
        assert len(est) == len(o)
        assert not est.localized.any()
        assert np.isnan(est.xyyaw).all()


@pytest.mark.parametrize("interval_s", [0.0, 0.2])
def test_causal_is_causal(obs: VPRObservations, interval_s: float) -> None:
    k = 700
    cfg = GraphConfig(causal_update_interval_s=interval_s)
    base = localize(obs, "gated", "causal", cfg)
    rng = np.random.default_rng(9)
    odom = obs.odom_xyyaw.copy()
    odom[k + 1 :, :2] += rng.normal(0, 3.0, (len(obs) - k - 1, 2))
    match = obs.match_index.copy()
    match[k + 1 :] = rng.integers(0, len(obs.ref_xyyaw), len(obs) - k - 1)
    mon = obs.verdicts["monitor"].copy()
    mon[k + 1 :] = ~mon[k + 1 :]
    o2 = VPRObservations(
        **{**obs.__dict__, "odom_xyyaw": odom, "match_index": match, "verdicts": {**obs.verdicts, "monitor": mon}}
    )
    changed = localize(o2, "gated", "causal", cfg)
    np.testing.assert_allclose(changed.xyyaw[: k + 1], base.xyyaw[: k + 1], atol=1e-9)
    np.testing.assert_allclose(changed.position_sigma_m[: k + 1], base.position_sigma_m[: k + 1], atol=1e-9)
    assert np.abs(changed.xyyaw[k + 1 :, :2] - base.xyyaw[k + 1 :, :2]).max() > 1.0
    # the smoother is not causal: the same change moves its earlier frames
    s1, s2 = localize(obs, "gated", "smooth"), localize(o2, "gated", "smooth")
    assert np.abs(s1.xyyaw[k - 5 : k + 1, :2] - s2.xyyaw[k - 5 : k + 1, :2]).max() > 1e-4


@pytest.mark.parametrize("policy", ["gated", "gated+cauchy"])
def test_causal_equals_smooth_at_last_frame_when_only_odometry_follows(obs: VPRObservations, policy: str) -> None:
    n_tail = 40
    mon = obs.verdicts["monitor"].copy()
    mon[-n_tail:] = False
    o = VPRObservations(**{**obs.__dict__, "verdicts": {**obs.verdicts, "monitor": mon}})
    # Unbounded lag: the causal MAP of the newest pose given everything equals the smoother's. iSAM2 takes one
    # Gauss-Newton step per update, so they agree to centimetres (a few mrad of heading), not to machine precision.
    cfg = GraphConfig(causal_lag_s=1e6, relinearize_skip=1, relative_error_tol=1e-9, position_sigma="none")
    c = localize(o, policy, "causal", cfg)
    s = localize(o, policy, "smooth", cfg)
    np.testing.assert_allclose(c.xyyaw[-1, :2], s.xyyaw[-1, :2], atol=0.06)
    assert abs(np.angle(np.exp(1j * (c.xyyaw[-1, 2] - s.xyyaw[-1, 2])))) < 5e-3
    # the tail is pure odometry in both: the same relative motion from the last fix
    last_fix = int(np.flatnonzero(mon)[-1])
    np.testing.assert_allclose(
        se2.between(c.xyyaw[last_fix], c.xyyaw[-1]), se2.between(s.xyyaw[last_fix], s.xyyaw[-1]), atol=1e-6
    )
    # before the tail they differ: the smoother sees later fixes
    assert np.nanmax(np.abs(c.xyyaw[: -2 * n_tail, :2] - s.xyyaw[: -2 * n_tail, :2])) > 1e-3


def test_causal_gated_is_accurate(obs: VPRObservations, smooth_results: dict[str, Estimate]) -> None:
    c = position_errors(localize(obs, "gated", "causal"), obs)
    u = position_errors(localize(obs, "ungated", "causal"), obs)
    s = position_errors(smooth_results["gated"], obs)
    assert c.mean() < 0.5 * u.mean()
    assert s.mean() <= c.mean() * 1.05


def test_warm_start_and_dead_reckoning_agree_on_a_short_log(obs: VPRObservations) -> None:
    # converged tightly, both starts reach the same minimum (at the default tolerance LM stops centimetres apart)
    tight = {"position_sigma": "none", "relative_error_tol": 1e-9}
    dr = localize(obs, "gated", "smooth", GraphConfig(init="dead_reckoning", **tight))
    fw = localize(obs, "gated", "smooth", GraphConfig(init="forward", **tight))
    assert dr.info["init"] == "dead_reckoning" and fw.info["init"] == "forward"
    np.testing.assert_allclose(dr.xyyaw[:, :2], fw.xyyaw[:, :2], atol=1e-3, equal_nan=True)


def test_pose_fix_factor_and_odometry_covariance(obs: VPRObservations, smooth_results: dict[str, Estimate]) -> None:
    est = localize(obs, "gated", "smooth", GraphConfig(fix_factor="pose", position_sigma="none"))
    assert position_errors(est, obs).mean() < 0.5 * position_errors(smooth_results["ungated"], obs).mean()

    # the log's covariance is the odometry *pose* covariance: build a drifting one from the model's steps
    q, source = step_covariance(obs.odom_xyyaw, None)
    assert source == "model"
    rot = se2.adjoint(np.column_stack([np.zeros((len(obs), 2)), obs.odom_xyyaw[:, 2]]))
    cumulative = np.cumsum(np.r_[np.zeros((1, 3, 3)), rot[:-1] @ q[1:] @ np.swapaxes(rot[:-1], 1, 2)], axis=0)
    floor = np.diag(np.asarray(OdometryNoise().sigma0) ** 2)
    q_back, source = step_covariance(obs.odom_xyyaw, cumulative)
    assert source == "covariance:cumulative"
    np.testing.assert_allclose(q_back[1:], q[1:] + floor, atol=1e-12)
    o = VPRObservations(**{**obs.__dict__, "odom_covariance": cumulative})
    no_floor = OdometryNoise(sigma0=(0.0, 0.0, 0.0))
    # The same noise either way gives the same minimum: converged tightly the two solves agree to a few micrometres
    # (LM's stopping point, not the model); 2 % more odometry noise would move the estimate by centimetres.
    tight = GraphConfig(position_sigma="none", relative_error_tol=1e-9)
    est2 = localize(o, "gated", "smooth", tight, odometry=no_floor)
    assert est2.info["odom_noise"] == "covariance:cumulative"
    est3 = localize(obs, "gated", "smooth", tight)
    np.testing.assert_allclose(est2.xyyaw[est3.localized], est3.xyyaw[est3.localized], atol=1e-4)
    # a constant covariance (what many drivers publish) says nothing about drift: the model is used
    const = VPRObservations(**{**obs.__dict__, "odom_covariance": np.repeat(floor[None], len(obs), 0)})
    assert localize(const, "gated", "smooth", GraphConfig(position_sigma="none")).info["odom_noise"] == "model"
    bad = q.copy()
    bad[10] = -np.eye(3)
    o_bad = VPRObservations(**{**obs.__dict__, "odom_covariance": bad})
    with pytest.raises(DataError, match="odom_covariance"):
        localize(o_bad, "gated", odometry=OdometryNoise(covariance_mode="per-step"))


def test_relative_covariance_matches_gtsam_marginal(obs: VPRObservations) -> None:
    """First-order propagation of the odometry covariance agrees with GTSAM on the chain it summarises."""
    import gtsam
    from gtsam.symbol_shorthand import X

    a, c = 100, 160
    q, _ = step_covariance(obs.odom_xyyaw, None)
    cum = np.cumsum(np.einsum("nij,njk,nlk->nil", _ad(obs.odom_xyyaw), q, _ad(obs.odom_xyyaw)), axis=0)
    cov = relative_covariance(obs.odom_xyyaw, cum, np.array([a]), np.array([c]))[0]
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose2(X(a), gtsam.Pose2(*obs.odom_xyyaw[a]), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    v = gtsam.Values()
    v.insert(X(a), gtsam.Pose2(*obs.odom_xyyaw[a]))
    for i in range(a + 1, c + 1):
        rel = gtsam.Pose2(*obs.odom_xyyaw[i - 1]).between(gtsam.Pose2(*obs.odom_xyyaw[i]))
        g.add(gtsam.BetweenFactorPose2(X(i - 1), X(i), rel, gtsam.noiseModel.Gaussian.Covariance(q[i])))
        v.insert(X(i), gtsam.Pose2(*obs.odom_xyyaw[i]))
    ref = gtsam.Marginals(g, v).marginalCovariance(X(c))
    np.testing.assert_allclose(cov, ref, rtol=0.02, atol=1e-9)


def _ad(p: np.ndarray) -> np.ndarray:
    import gtsam

    return np.stack([gtsam.Pose2(*x).AdjointMap() for x in p])


def test_bad_input() -> None:
    o = synthetic_observations(n=120, seed=1)
    with pytest.raises(VprfuseError, match="policy"):
        localize(o, "no-such-policy")
    with pytest.raises(VprfuseError, match="mode"):
        localize(o, "gated", "online")
    no_monitor = VPRObservations(**{**o.__dict__, "verdicts": {"vpr": o.verdicts["vpr"]}})
    with pytest.raises(VprfuseError, match="'gated'.*monitor"):
        localize(no_monitor, "gated")
    with pytest.raises(VprfuseError, match="'oracle'"):
        localize(no_monitor, "oracle")
    with pytest.raises(VprfuseError, match="'soft'.*probability"):
        localize(VPRObservations(**{**o.__dict__, "probability": None}), "soft")
    assert localize(o, "hoq", "smooth").mode == "causal"  # causal by construction answers a smooth request
    odom = o.odom_xyyaw.copy()
    odom[5, 0] = np.nan
    with pytest.raises(VprfuseError, match="odom_xyyaw"):
        VPRObservations(**{**o.__dict__, "odom_xyyaw": odom})
    ref = o.ref_xyyaw.copy()
    ref[:] = np.nan
    with pytest.raises(VprfuseError, match="reference"):
        VPRObservations(**{**o.__dict__, "ref_xyyaw": ref})
    with pytest.raises(VprfuseError, match="fix_sigma"):
        localize(o, "gated", fix_sigma_m=-1.0)


def test_single_frame_log() -> None:
    o = synthetic_observations(n=120, seed=2)
    single = dict(o.__dict__)
    for k in ("times_s", "odom_xyyaw", "match_index", "match_distance", "probability", "gt_xyyaw"):
        single[k] = single[k][:1]
    single["verdicts"] = {k: np.ones(1, dtype=bool) for k in o.verdicts}
    o1 = VPRObservations(**single)
    for mode in ("smooth", "causal"):
        est = localize(o1, "gated", mode)
        assert est.localized.all()
        np.testing.assert_allclose(est.xyyaw[0, :2], o1.match_xyyaw[0, :2], atol=1e-6)


# ----------------------------------------------------------------------------------------------------------------
# HoQ as a graph


def _toy(ex: dict, accepted_key: str) -> dict:
    t = ex["hoq_toy"]
    n = len(t["match_index"])
    odom_x = 0.102 * np.arange(n)
    return {
        "odometer_m": odom_x - odom_x[0],
        "match_index": np.array(t["match_index"]),
        "match_distance": np.array(t["match_distance"]),
        "accepted": np.array(t[accepted_key], dtype=bool),
        "ref_arclength_m": np.cumsum(np.r_[0.0, np.full(100, 0.1)]),
    }


def test_hoq_toy_matches_worked_example(reference_examples: dict) -> None:
    t = reference_examples["hoq_toy"]
    j = t["decision_index"]
    for key, want in [("accepted_baseline", "baseline_est_ref_index"), ("accepted_verified", "verified_est_ref_index")]:
        args = _toy(reference_examples, key)
        est = hoq_along_track(**args, history_m=1.5, start_m=0.0)
        assert est[j] == t[want]
        best = hoq_best_fix(args["odometer_m"], args["match_distance"], args["accepted"], 1.5, 0.0)
        assert best[j] >= t["window_start"]
    args = _toy(reference_examples, "accepted_baseline")
    args["accepted"][:] = False
    assert (hoq_along_track(**args, history_m=1.5, start_m=0.0) == -1).all()


def test_hoq_toy_matches_reference_implementation(reference_examples: dict) -> None:
    for key in ("accepted_baseline", "accepted_verified"):
        args = _toy(reference_examples, key)
        for start in (0.0, 2.0, 10.0):
            np.testing.assert_array_equal(
                hoq_along_track(**args, history_m=1.5, start_m=start),
                hoq_reference(**args, history_m=1.5, start_m=start),
            )


def test_hoq_graph_equals_reference_on_random_decisions() -> None:
    rng = np.random.default_rng(42)
    n_decisions = 0
    for trial in range(12):
        n = int(rng.integers(60, 200))
        n_ref = int(rng.integers(50, 300))
        s_ref = np.cumsum(np.r_[0.0, rng.uniform(0.05, 0.3, n_ref - 1)])
        steps = rng.uniform(0.0, 0.25, n)
        steps[rng.random(n) < 0.1] = 0.0  # standing still: repeated odometer values
        w = np.cumsum(steps) - steps[0]
        args = {
            "odometer_m": w,
            "match_index": rng.integers(0, n_ref, n),
            "match_distance": rng.choice([0.3, 0.4, 0.5, 0.6], n) if trial % 2 else rng.uniform(0, 1, n),
            "accepted": rng.random(n) < rng.uniform(0.05, 0.9),
            "ref_arclength_m": s_ref,
        }
        hist = float(rng.choice([0.5, 1.5, 3.0]))
        start = float(rng.choice([0.0, 1.0, 5.0]))
        got = hoq_along_track(**args, history_m=hist, start_m=start)
        want = hoq_reference(**args, history_m=hist, start_m=start)
        np.testing.assert_array_equal(got, want, err_msg=f"trial {trial}")
        n_decisions += n
    assert n_decisions >= 1000


def test_hoq_2d_policy_is_the_subgraph_map(obs: VPRObservations) -> None:
    import gtsam
    from gtsam.symbol_shorthand import X

    cfg = LocalizerConfig(hoq=HoQConfig(start_m=5.0))
    est = localize_policy(obs, "hoq", "causal", cfg)
    best = hoq_best_fix(obs.odometer_m, obs.match_distance, obs.verdicts["monitor"], 1.5, 5.0)
    np.testing.assert_array_equal(est.localized, best >= 0)
    rng = np.random.default_rng(5)
    for j in rng.choice(np.flatnonzero(best >= 0), 5, replace=False):
        g, v = hoq_subgraph(obs, int(j), int(best[j]), cfg)
        res = gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
        p = res.atPose2(X(int(j)))
        np.testing.assert_allclose(est.xyyaw[j], [p.x(), p.y(), p.theta()], atol=1e-6)
        cov = gtsam.Marginals(g, res).marginalCovariance(X(int(j)))
        np.testing.assert_allclose(est.position_sigma_m[j], np.sqrt(0.5 * (cov[0, 0] + cov[1, 1])), rtol=0.02)
    # on this route (same direction, small lateral offset) the 2-D answer stays close to the 1-D one
    ref1d = hoq_along_track(
        obs.odometer_m, obs.match_index, obs.match_distance, obs.verdicts["monitor"], obs.ref_arclength_m, 1.5, 5.0
    )
    loc = est.localized
    gap = np.abs(obs.ref_arclength_m[est.ref_index[loc]] - obs.ref_arclength_m[ref1d[loc]])
    assert np.median(gap) < 0.3
    # HoQ on the monitor beats HoQ on every match
    hoq_vpr = Policy("hoq:vpr", backend="hoq", gate="vpr", modes=frozenset({"causal"}))
    e_vpr = position_errors(localize_policy(obs, hoq_vpr, "causal", cfg), obs)
    assert position_errors(est, obs).mean() < e_vpr.mean()


def test_the_sigma_is_honest_where_the_model_holds_and_not_for_a_gaussian_fit_to_wrong_fixes() -> None:
    # drifting odometry, the oracle's fixes all right: the marginals should cover the error as a Gaussian would
    obs = simulate_log(3000, step_m=0.1, outlier_fraction=0.25, odometry="drifting", monitor=(0.9, 0.98), seed=0)
    for mode in ("causal", "smooth"):
        assert evaluate(localize_policy(obs, "oracle", mode), obs)["within_3_sigma"] >= 0.95
    # the plain Gaussian gate believes the few far wrong matches it accepts: small sigma, large error; with the
    # chi-square test (``gated``) they are gone and the sigma holds again
    assert evaluate(localize_policy(obs, "gated:plain", "smooth"), obs)["within_3_sigma"] < 0.5
    assert evaluate(localize_policy(obs, "gated", "smooth"), obs)["within_3_sigma"] >= 0.95


@pytest.mark.parametrize(
    "field",
    [
        {"relinearize_skip": 0},  # GTSAM divides by it: SIGFPE, the process dies, unless refused first
        {"causal_lag_s": -1.0},
        {"kernel_params": {"cauchy": -1.0}},
        {"mixture_outlier_sigma_m": 0.0},
        {"max_iterations": -5},
        {"gnc_inlier_probability": 2.0},
        {"sigma_samples": 0},
        {"ordering": "NATURAL"},
    ],
)
def test_a_bad_graph_setting_is_a_config_error_naming_it(field) -> None:
    obs = synthetic_observations(200)
    with pytest.raises(ConfigError, match=f"graph field '{next(iter(field))}"):
        localize(obs, "gated", "smooth", GraphConfig(**field))
