"""The topometric filter and smoother on a simulated long route with mostly wrong best matches."""

from __future__ import annotations

import numpy as np
import pytest

from vprfuse.errors import ConfigError, DataError, VprfuseError
from vprfuse.fusion.core.config import LocalizerConfig, TopoConfig
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.observations import MatchCandidates, VPRObservations
from vprfuse.fusion.core.policies import POLICIES, policy_set
from vprfuse.fusion.core.topo import _frame_stats, _Motion, measurement_ratios, route_grid, run_topo
from vprfuse.fusion.core.topo_graph import segment_starts
from vprfuse.fusion.evaluation.metrics import evaluate, project_to_path
from vprfuse.fusion.evaluation.routes import (
    image_gap,
    kidnap,
    relocalization_distance_m,
    start_midway,
)
from vprfuse.fusion.evaluation.simulation import simulate_route_log
from vprfuse.integrity.matching import distance_matrix, match


@pytest.fixture(scope="module")
def route() -> VPRObservations:
    """3,000 frames (300 m) over 300 references; 30 % of best matches in tolerance, drifting odometry."""
    return simulate_route_log(3000, 300, k=64, seed=4)


def _along(est, obs: VPRObservations) -> float:
    return evaluate(est, obs, along_track="polyline")["along_track_mean_m"]


def _error_all_frames(s_m: np.ndarray, obs: VPRObservations) -> np.ndarray:
    return np.abs(s_m - project_to_path(obs.gt_xyyaw[:, :2], obs.ref_xyyaw[:, :2]).arclength_m)


def test_registry_and_sets() -> None:
    for name in ("topo", "topo+graph"):
        assert name in policy_set("compare") and name in policy_set("demo")
        assert POLICIES[name].needs_probability
    assert not POLICIES["topo:vpr"].needs_probability and POLICIES["topo"].modes == {"causal", "smooth"}


@pytest.mark.parametrize("n_ref", [90, 91])  # even and odd: the median of an even row is the mean of two
def test_nearest_candidates_equal_a_full_sort(n_ref: int) -> None:
    """The matching's candidates are the first K of a full sort of its distances, whatever the chunking."""
    rng = np.random.default_rng(0)
    q, r = rng.normal(size=(37, 16)).astype(np.float32), rng.normal(size=(n_ref, 16)).astype(np.float32)
    c = match(q, r, layouts=("distance",), max_elements=200, workers=2, candidates=12).candidates  # several tasks
    d = distance_matrix(q, r)
    np.testing.assert_array_equal(c.index, np.argsort(d, axis=1, kind="stable")[:, :12])
    np.testing.assert_allclose(c.distance, np.sort(d, axis=1)[:, :12], rtol=1e-5)
    np.testing.assert_allclose(c.row_median, np.median(d, axis=1), rtol=1e-6)
    one = match(q, r, layouts=("192",), workers=1, candidates=12).candidates  # other task sizes, the 192 features
    np.testing.assert_array_equal(one.index, c.index)
    np.testing.assert_array_equal(one.distance, c.distance)
    assert match(q, r, layouts=("distance",), candidates=500).candidates.k == n_ref  # capped at the references
    assert match(q, r, layouts=("distance",)).candidates is None


def test_grid_covers_route_and_every_reference() -> None:
    s = np.concatenate([np.arange(0, 10, 0.3), 10 + np.arange(0, 5, 0.01)])  # sparse, then denser than the cells
    ref = np.column_stack([s, np.zeros_like(s), np.zeros_like(s)])
    g = route_grid(ref, tolerance_m=1.0)
    assert g.cell_s[-1] >= s[-1] - 1e-9 and np.all(np.diff(g.cell_s) > 0)
    assert 0.1 <= g.cell_m <= 0.5 and g.shared  # median spacing 0.01 m clipped to tolerance / 10
    covered = np.union1d(g.cell_ref, np.arange(len(s))[np.abs(g.cell_s[g.ref_cell] - s) <= g.cell_m / 2 + 1e-9])
    assert len(covered) == len(s)
    assert np.all(np.abs(g.ref_s[g.cell_ref] - g.cell_s) <= 0.3 / 2 + 1e-9)


def _every_reference_a_candidate(rng: np.random.Generator, n: int, n_ref: int = 50):
    """Random distances of ``n`` frames to ``n_ref`` references at 1 m spacing, every reference a candidate:
    ``(ref_s, d, idx, candidates)``."""
    ref_s = np.arange(n_ref, dtype=np.float64)
    d = rng.uniform(0.3, 0.7, (n, n_ref))
    idx = np.argsort(d, axis=1)
    return ref_s, d, idx, MatchCandidates(idx, np.take_along_axis(d, idx, 1), np.median(d, axis=1))


def test_measurement_model_puts_the_monitor_probability_on_the_best_match() -> None:
    """With every reference a candidate and w -> 1, the likelihood is the pointing distribution with mass p on the
    best match's tolerance neighbourhood: its share there must be p, whatever the distances."""
    ref_s, d, idx, cand = _every_reference_a_candidate(np.random.default_rng(1), 6)
    p = np.array([0.05, 0.2, 0.5, 0.7, 0.9, 0.95])
    ratios, tau = measurement_ratios(cand, ref_s, 1.5, 1 - 1e-9, p, 0.2)
    lik = ratios / ratios.sum(axis=1, keepdims=True)
    near = np.abs(ref_s[idx] - ref_s[idx[:, :1]]) <= 1.5
    np.testing.assert_allclose((lik * near).sum(axis=1), p, rtol=1e-4)
    # without a monitor: the exponential tilt of the distances, exp(-(d - d_min) / tau), tau a share of the row's
    # spread (median minus best)
    ratios, _ = measurement_ratios(cand, ref_s, 1.5, 1 - 1e-9, None, 0.2)
    d_sorted = np.sort(d, axis=1)
    tau = 0.2 * (np.median(d, axis=1) - d_sorted[:, 0])
    expected = np.exp(-(d_sorted - d_sorted[:, :1]) / tau[:, None])
    np.testing.assert_allclose(ratios / ratios[:, :1], expected, rtol=1e-4)


def test_the_monitor_probability_goes_to_the_match_it_judged() -> None:
    """Standardised candidates may rank another reference first; p still belongs to the VPR best match."""
    ref_s, _, idx, cand = _every_reference_a_candidate(np.random.default_rng(2), 4)
    judged = idx[:, 10]  # the judged match is only the 11th candidate
    p = np.full(len(idx), 0.9)
    ratios, _ = measurement_ratios(cand, ref_s, 1.5, 1 - 1e-9, p, 0.2, best_index=judged)
    lik = ratios / ratios.sum(axis=1, keepdims=True)
    near = np.abs(ref_s[idx] - ref_s[judged][:, None]) <= 1.5
    np.testing.assert_allclose((lik * near).sum(axis=1), p, rtol=1e-4)


def test_an_unverified_probability_leaves_the_image_alone() -> None:
    """Two look-alike places: the image points at both alike. A mid-high p on a match the monitor rejects must not
    break that tie (it did before verification gated the probability); an accepted match's p does."""
    n_ref = 40
    ref_s = np.arange(n_ref, dtype=np.float64)
    d = np.full((2, n_ref), 0.8)
    d[:, 5] = d[:, 30] = 0.2  # place 5 and its copy 30, equally close
    d[:, 30] += 1e-4  # place 5 is the best match by a hair
    idx = np.argsort(d, axis=1, kind="stable")
    cand = MatchCandidates(idx, np.take_along_axis(d, idx, 1), np.median(d, axis=1))
    p = np.array([0.8, 0.8])
    verified = np.array([False, True])
    ratios, _ = measurement_ratios(cand, ref_s, 1.5, 0.5, p, 0.2, verified=verified)
    plain, _ = measurement_ratios(cand, ref_s, 1.5, 0.5, None, 0.2)
    at = {int(j): k for k, j in enumerate(idx[0])}
    np.testing.assert_allclose(ratios[0], plain[0], rtol=1e-5)  # rejected: the image's own likelihood
    assert ratios[0, at[5]] / ratios[0, at[30]] < 1.01
    assert ratios[1, at[5]] / ratios[1, at[30]] > 2.0  # accepted: the monitor's p goes to the best match


def test_motion_moves_mass_and_its_backward_is_the_transpose() -> None:
    n = 200
    b = np.zeros(n)
    b[50] = 1.0
    op = _Motion(shift=7, var=4.0, lam=0.0)
    out = op.forward(b)
    cells = np.arange(n)
    assert out.sum() == pytest.approx(1.0)
    assert np.dot(out, cells) == pytest.approx(57.0, abs=1e-9)
    assert np.dot(out, (cells - 57.0) ** 2) == pytest.approx(4.0, rel=1e-3)
    rng = np.random.default_rng(2)
    for shift, var, lam in ((3, 2.0, 0.01), (-5, 0.0, 0.0), (198, 9.0, 0.2)):
        op = _Motion(shift, var, lam)
        x, y = rng.random(n), rng.random(n)
        assert np.dot(op.forward(x), y) == pytest.approx(np.dot(x, op.backward(y)), rel=1e-12)


def test_global_localization_through_aliasing(route: VPRObservations) -> None:
    """70 % of best matches are wrong: the filter finds the place from a uniform start and keeps it."""
    causal = localize(route, "topo", "causal")
    smooth = localize(route, "topo", "smooth")
    tol = route.tolerance_m
    assert causal.localized.mean() > 0.95 and smooth.localized.all()
    assert _along(causal, route) < 1.5 * tol
    assert _along(smooth, route) < 0.5 * tol
    assert _along(smooth, route) <= _along(causal, route)
    # the causal filter uses no future frame: a truncated log gives the same estimates
    short = localize(route.subset(slice(0, 1500)), "topo", "causal")
    np.testing.assert_allclose(short.info["arclength_m"], causal.info["arclength_m"][:1500])
    # the same log with every best match kept but only the monitor: the gated graph is far off
    gated = localize(route, "gated", "causal")
    assert _along(gated, route) > 3 * _along(causal, route)


def test_topo_graph_gives_a_pose_and_sigma(route: VPRObservations) -> None:
    for mode in ("causal", "smooth"):
        est = localize(route, "topo+graph", mode)
        assert est.localized.mean() > 0.95 and _along(est, route) < 1.5 * route.tolerance_m
        sig = est.position_sigma_m[est.localized]
        assert np.isfinite(sig).all() and (sig > 0).all()
        assert est.info["segments"] == 1 and len(est.info["topo_fixes"]) > 100


@pytest.mark.parametrize("case", ["midway", "gap", "kidnap"])
def test_recovers_after_a_kidnap(route: VPRObservations, case: str) -> None:
    if case == "midway":
        obs, event = start_midway(route, 1500), 0
    elif case == "gap":
        obs, event = image_gap(route, 80.0, 50.0)
    else:
        obs, event = kidnap(route, 80.0, 50.0)
        assert len(obs) < len(route) and obs.odometer_m[-1] < route.odometer_m[-1] - 45
    est = localize(obs, "topo", "causal")
    err = _error_all_frames(est.info["arclength_m"], obs)
    dist = relocalization_distance_m(err, obs.odometer_m, event, obs.tolerance_m)
    assert dist < 60.0, dist
    if case == "kidnap":
        graph = localize(obs, "topo+graph", "causal")
        assert graph.info["segments"] >= 2  # the jump cut the graph
        after = np.flatnonzero(obs.odometer_m > obs.odometer_m[event] + dist + 10)
        assert np.nanmean(_error_all_frames_xy(graph, obs)[after]) < 2 * obs.tolerance_m


def _error_all_frames_xy(est, obs: VPRObservations) -> np.ndarray:
    out = np.full(len(obs), np.nan)
    ok = est.localized
    out[ok] = _error_all_frames(project_to_path(est.xyyaw[ok, :2], obs.ref_xyyaw[:, :2]).arclength_m, obs.subset(ok))
    return out


def test_segments_cut_where_fixes_jump() -> None:
    odom = np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)])
    poses = odom.copy()
    poses[6:, 0] += 100.0
    assert segment_starts(np.arange(10), poses, odom, 1.0).tolist() == [0, 6]


def test_relocalization_distance() -> None:
    odo = np.arange(100.0)
    err = np.full(100, 5.0)
    err[30:] = 0.5
    err[40] = 3.0  # a blip: the run must restart after it
    assert relocalization_distance_m(err, odo, 10, 1.0, hold_m=20) == 31.0
    assert relocalization_distance_m(np.full(100, 5.0), odo, 0, 1.0) == np.inf


def test_missing_candidates_and_bad_settings(route: VPRObservations) -> None:
    bare = VPRObservations(**{**route.__dict__, "candidates": None})
    with pytest.raises(DataError, match="candidates"):
        localize(bare, "topo")
    with pytest.raises(DataError, match="probability"):
        localize(VPRObservations(**{**route.__dict__, "probability": None}), "topo")
    with pytest.raises(ConfigError, match="weight_max"):
        localize(route, "topo", config=LocalizerConfig(topo=TopoConfig(weight_max=1.5)))
    with pytest.raises(ConfigError, match="monitor_frames"):
        localize(route, "topo", config=LocalizerConfig(topo=TopoConfig(monitor_frames="rejected")))
    bad = MatchCandidates(route.candidates.index[:5], route.candidates.distance[:5], route.candidates.row_median[:5])
    with pytest.raises(VprfuseError, match="candidates"):
        VPRObservations(**{**route.__dict__, "candidates": bad})


def test_memory_is_bounded_in_smoothing(route: VPRObservations) -> None:
    """The smoother keeps about sqrt(N) beliefs, so a log 4x longer costs about 2x the checkpoint memory; here
    only its result is checked against the causal filter at the last frame (where both use the same data)."""
    res_s = run_topo(route, route.probability, "smooth", TopoConfig())
    res_c = run_topo(route, route.probability, "causal", TopoConfig())
    assert res_s.s_m[-1] == pytest.approx(res_c.s_m[-1], abs=1e-6)
    assert res_s.confidence[-1] == pytest.approx(res_c.confidence[-1], rel=1e-6)


def test_standardised_candidates_through_observe() -> None:
    from vprfuse.datasets.synthetic import make_pair
    from vprfuse.fusion.core.observe import observe

    pair = make_pair("campus", "adverse", seed=0, descriptor="hog", length_m=60.0)
    obs = observe(pair.reference, pair.query, {"monitor": None}, pair.tolerance_m, standardise=True)
    assert obs.candidates.standardised and obs.metadata["candidates"] == "standardised"
    assert np.all((obs.candidates.index == obs.match_index[:, None]).any(axis=1))
    assert np.isfinite(_along(localize(obs, "topo:vpr", "causal"), obs))
    with pytest.raises(ConfigError, match="standardise_lag_m"):
        observe(pair.reference, pair.query, {}, pair.tolerance_m, standardise=True, standardise_lag_m=-1.0)


def test_the_sigma_is_a_gaussians_sigma_reaches_a_rival_mode_and_ignores_the_uniform_share() -> None:
    ref = np.column_stack([np.arange(0.0, 1000.0, 0.5), np.zeros(2000), np.zeros(2000)])
    grid = route_grid(ref, tolerance_m=1.0, cell_m=0.5)
    s = grid.cell_s

    def stats(g: np.ndarray) -> tuple[float, float, float, float]:
        return _frame_stats(g, grid, half=2)

    gauss = np.exp(-0.5 * ((s - 400.0) / 3.0) ** 2)
    est, sig, _, _ = stats(gauss)
    assert est == pytest.approx(400.0, abs=0.01) and sig == pytest.approx(3.0, abs=0.5)  # half a cell of rounding
    # a thin uniform share (the kidnap prior) leaves it alone; a root-mean-square spread would be ~ 30 m here
    thin = gauss / gauss.sum() + 0.005 / len(s)
    assert stats(thin)[1] == pytest.approx(sig)
    # a rival hypothesis 200 m away with 45 % of the mass: the 68 % interval must reach it
    rival = gauss + 0.8 * np.exp(-0.5 * ((s - 600.0) / 3.0) ** 2)
    assert stats(rival)[1] >= 195.0


def test_the_sigma_matches_a_brute_force_search_of_the_centred_interval() -> None:
    ref = np.column_stack([np.arange(0.0, 200.0, 0.5), np.zeros(400), np.zeros(400)])
    grid = route_grid(ref, tolerance_m=1.0, cell_m=0.5)
    rng = np.random.default_rng(4)
    for trial in range(300):
        g = rng.random(grid.n) ** rng.choice([1, 20, 200])  # flat to very peaked
        if trial % 3 == 0:
            g[: rng.integers(0, grid.n)] = 0.0  # beliefs against the route's ends
        if g.sum() == 0:
            continue
        c = int(np.argmax(g))
        k = next(k for k in range(grid.n) if g[max(0, c - k) : c + k + 1].sum() >= 0.6827 * g.sum())
        assert _frame_stats(g, grid, half=2)[1] == pytest.approx((k + 0.5) * grid.cell_m), trial
