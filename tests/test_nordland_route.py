"""Localizing where most matches are wrong, on real images: the Nordland route (places 1788-3575, HOG, MLP trained
on places 0-1787), default and better odometry. No solver exception reaches the caller, smoothing never ends above
its causal start, and the topometric policies localize where every graph policy fails. Skips without
../shared/data."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from vprfuse.fusion.core.batch import objective
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.factors import values_from
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.policies import get_policy
from vprfuse.fusion.core.problem import build_problem
from vprfuse.fusion.evaluation.metrics import evaluate
from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, train_route_monitor

pytestmark = pytest.mark.slow

GRAPH_POLICIES = ("ungated", "gated", "soft", "robust:cauchy", "gated+cauchy", "oracle")


@pytest.fixture(scope="module")
def logs(shared_data) -> dict:
    monitor = train_route_monitor([nordland_pair(0, 1)], epochs=50)
    return {odo: nordland_route(odo, monitor=monitor) for odo in ("default", "better")}


def _along(est, obs) -> float:
    return evaluate(est, obs, along_track="polyline")["along_track_mean_m"]


def test_the_seasons_can_be_swapped(shared_data) -> None:
    forward = nordland_pair(1788, 2, 20)
    reverse = nordland_pair(1788, 2, 20, seasons=("winter", "summer"))
    assert (reverse.reference.metadata["condition"], reverse.query.metadata["condition"]) == ("winter", "summer")
    np.testing.assert_array_equal(reverse.reference.images, forward.query.images)
    np.testing.assert_array_equal(reverse.query.images, forward.reference.images)


def test_the_route_is_the_issue_regime(logs: dict) -> None:
    obs = logs["default"]
    good, acc = obs.verdicts["oracle"], obs.verdicts["monitor"]
    assert 0.25 < good.mean() < 0.30  # 27.6 % of best matches in tolerance
    assert 0.55 < (good & acc).sum() / acc.sum() < 0.75  # the monitor accepts at about 65 % precision


@pytest.mark.parametrize("policy", ["soft", "gated+cauchy"])
def test_solver_failures_are_recovered_with_a_warning(logs: dict, policy: str, caplog) -> None:
    obs = logs["better"]
    for mode in ("causal", "smooth"):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="vprfuse"):
            est = localize(obs, policy, mode)  # raised IndeterminantLinearSystemException before the recovery
        events = est.info.get("solver_events", [])
        assert events, f"{policy} {mode}: the solver failure to recover from no longer happens here; pick another case"
        assert all(e["error"].startswith("indeterminate linear system") for e in events)
        warnings = [r.getMessage() for r in caplog.records if r.name.startswith("vprfuse")]
        assert len(warnings) == len(events) and all("\n" not in w for w in warnings)
        assert np.isfinite(est.xyyaw[est.localized]).all()


def test_smoothing_never_ends_above_its_causal_pass(logs: dict) -> None:
    """The batch result's objective is at most that of the policy's own causal estimate, computed independently."""
    for odo, obs in logs.items():
        for name in GRAPH_POLICIES:
            policy = get_policy(name)
            smooth = localize(obs, policy, "smooth")
            causal = localize(obs, policy, "causal")
            pb = build_problem(obs, policy, LocalizerConfig())
            causal_cost = objective(pb).evaluate(values_from(causal.xyyaw[pb.f0 :], pb.f0))
            assert smooth.info["init"] == "causal"
            assert smooth.info["final_cost"] <= causal_cost * (1 + 1e-9), (odo, name)
            assert "iterations" in smooth.info and "converged" in smooth.info and "kept" in smooth.info


def test_oracle_smoothing_is_no_longer_hundreds_of_metres_off(logs: dict) -> None:
    obs = logs["default"]
    causal, smooth = localize(obs, "oracle", "causal"), localize(obs, "oracle", "smooth")
    assert _along(smooth, obs) <= _along(causal, obs) < 3.0  # was 790 m smoothed against 1.8 m causal


def test_topometric_policies_localize_the_route(logs: dict) -> None:
    for odo, obs in logs.items():
        for name in ("topo", "topo+graph"):
            res = {m: _along(localize(obs, name, m), obs) for m in ("causal", "smooth")}
            assert res["smooth"] <= res["causal"] <= 5.0, (odo, name, res)
        assert _along(localize(obs, "gated+cauchy", "causal"), obs) > 50.0  # the graph alone still fails here


def test_topo_graph_localizes_the_reversed_seasons(shared_data) -> None:
    """Winter reference, summer query: a season pair no default was chosen on (``docs/topometric.md``). Here ``topo``
    alone follows a look-alike 413 m back for about 35 m; ``topo+graph`` bridges it with odometry, and standardised
    candidates take it out of ``topo``'s evidence."""
    seasons = ("winter", "summer")
    monitor = train_route_monitor([nordland_pair(0, 1, seasons=seasons)], epochs=50)
    obs = nordland_route("default", monitor=monitor, seasons=seasons)
    res = {m: _along(localize(obs, "topo+graph", m), obs) for m in ("causal", "smooth")}
    assert res["smooth"] <= res["causal"] <= 5.0, res
    topo = _along(localize(obs, "topo", "causal"), obs)
    assert topo > res["causal"]  # the failure the graph bridges
    # standardised candidates remove the look-alike (a map stretch near every query) from the filter's evidence
    std = nordland_route("default", monitor=monitor, seasons=seasons, standardise=True)
    assert _along(localize(std, "topo", "causal"), std) < min(1.0, topo / 5)
