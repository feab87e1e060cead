"""Solver failures are handled where they happen, and smoothing never ends above the causal pass it starts from."""

from __future__ import annotations

import logging

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from vprfuse.errors import SolverError, VprfuseError
from vprfuse.fusion.core.batch import batch_sigma, objective
from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig, OdometryNoise
from vprfuse.fusion.core.factors import lm_params, solver_message, values_from
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.policies import get_policy
from vprfuse.fusion.core.problem import build_problem, fixes_outside_bound
from vprfuse.fusion.evaluation.simulation import simulate_route_log


@pytest.fixture(scope="module")
def log():
    """600 frames, 60 references, 30 % of best matches right: the gated and robust graphs struggle."""
    return simulate_route_log(600, 60, k=16, seed=7)


def test_solver_message_is_one_line() -> None:
    text = (
        "\nIndeterminate linear system detected while working near variable\n8646911284551352321 (Symbol: x1).\n\nMore"
    )
    assert solver_message(RuntimeError(text)) == "indeterminate linear system near x1"
    assert solver_message(ValueError("bad covariance. details")) == "bad covariance"
    assert issubclass(SolverError, VprfuseError)  # the CLI turns it into one line and exit 2


def test_unsolvable_causal_problem_raises_solver_error_after_recovery(log, caplog) -> None:
    """Odometry sigma 1e-12 against metre-level fixes: iSAM2's system is indeterminate however it is rebuilt."""
    config = LocalizerConfig(odometry=OdometryNoise(sigma0=(1e-12, 1e-12, 1e-12), sigma_per_m=(0.0, 0.0, 0.0)))
    with caplog.at_level(logging.WARNING, logger="vprfuse"), pytest.raises(SolverError, match="causal smoother"):
        localize(log, "gated", "causal", config)
    stages = [r.getMessage() for r in caplog.records]
    assert any("rebuilt the smoother" in m for m in stages) and any(
        "dropped this update's VPR fixes" in m for m in stages
    )
    # smoothing the same problem falls back from the failed causal start to dead reckoning, with a record of it
    est = localize(log, "gated", "smooth", config)
    assert est.info["init"] == "dead_reckoning"
    assert est.info["solver_events"][0]["stage"] == "causal start"


def test_marginals_of_an_ill_posed_graph_fall_back_to_a_regularised_one(log) -> None:
    """Position-only fixes and no odometry: the heading is free and gtsam.Marginals raises."""
    pb = build_problem(log, get_policy("ungated"), LocalizerConfig(graph=GraphConfig(position_sigma="full")))
    g = gtsam.NonlinearFactorGraph()
    for i in range(pb.f0, pb.f0 + 5):
        g.add(gtsam.PoseTranslationPrior2D(X(i), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 1.0)))
    result = values_from(np.zeros((5, 3)), pb.f0)
    with pytest.raises(RuntimeError):
        gtsam.Marginals(g, result)
    events: list = []
    sig, anchor_cov = batch_sigma(pb, g, result, 5, events)
    assert anchor_cov is not None and anchor_cov.shape == (3, 3)
    assert np.all(np.isfinite(sig)) and sig == pytest.approx(np.full(5, 1.0), rel=1e-3)
    assert events and events[0]["stage"] == "marginals"


@pytest.mark.parametrize(
    "policy", ["ungated", "gated:plain", "soft", "robust:cauchy", "robust:dcs", "gated+cauchy", "oracle"]
)
def test_smoothing_is_never_above_its_causal_start(log, policy: str) -> None:
    """The smoothed objective is at most that of the policy's own causal estimate (computed here independently)."""
    pol = get_policy(policy)
    config = LocalizerConfig(graph=GraphConfig(position_sigma="none"))
    smooth = localize(log, pol, "smooth", config)
    causal = localize(log, pol, "causal", config)
    pb = build_problem(log, pol, config)
    causal_cost = objective(pb).evaluate(values_from(causal.xyyaw[pb.f0 :], pb.f0))
    assert smooth.info["init"] == "causal"
    assert smooth.info["start_cost"] == pytest.approx(causal_cost, rel=1e-9)
    assert smooth.info["final_cost"] <= causal_cost
    assert smooth.info["kept"] in ("solution", "start") and isinstance(smooth.info["converged"], bool)


def test_auto_start_keeps_the_lower_final_cost(log) -> None:
    config = LocalizerConfig(graph=GraphConfig(init="auto", position_sigma="none"))
    est = localize(log, "gated+cauchy", "smooth", config)
    costs = est.info["final_costs"]
    assert set(costs) == {"causal", "dead_reckoning"}
    assert est.info["final_cost"] == min(costs.values()) and est.info["init"] == min(costs, key=costs.get)


def test_fixes_outside_bound_counts_fixes_beyond_the_noise_99_percent_region() -> None:
    # the 99 % region of N(0, sigma^2 I) in 2-D has radius sigma * sqrt(-2 ln 0.01) = 3.035 sigma
    est = np.zeros((4, 2))
    fixes = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.1], [40.0, 0.0]])
    assert fixes_outside_bound(est, fixes, 1.0) == pytest.approx(0.5)
    assert fixes_outside_bound(est, fixes, 2.0) == pytest.approx(0.25)
    assert np.isnan(fixes_outside_bound(np.zeros((0, 2)), np.zeros((0, 2)), 1.0))


def test_fix_model_check_tells_a_fitting_model_from_a_rejected_one(log) -> None:
    """70 % of the matches are wrong: the ungated Gaussian graph cannot fit them, the oracle's fixes fit."""
    config = LocalizerConfig(graph=GraphConfig(position_sigma="none"))
    for mode in ("causal", "smooth"):
        oracle = localize(log, "oracle", mode, config).info["fixes_outside_bound"]
        ungated = localize(log, "ungated", mode, config).info["fixes_outside_bound"]
        assert oracle <= 0.02, (mode, oracle)
        assert ungated >= 0.5, (mode, ungated)


def test_diagonal_damping_reaches_the_lm_parameters() -> None:
    assert not lm_params(GraphConfig()).getDiagonalDamping()
    assert lm_params(GraphConfig(diagonal_damping=True)).getDiagonalDamping()
