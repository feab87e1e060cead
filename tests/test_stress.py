"""The stress matrix: thinning to a fix rate, degraded odometry, the cell ranking, the heat map and the benchmark."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vprfuse.app import plots
from vprfuse.datasets.synthetic import make_pair
from vprfuse.datasets.traverse import path_length_m
from vprfuse.errors import ConfigError, VprfuseError
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.core.policies import POLICIES, policy_set
from vprfuse.fusion.evaluation.stress import (
    ODOMETRY,
    at_rate,
    best_pair,
    stress_matrix,
    stress_table,
    with_odometry,
)
from vprfuse.integrity.training import train_monitor

POLICIES_SMALL = ("ungated", "robust:cauchy", "gnc", "gated", "soft", "oracle")


@pytest.fixture(scope="module")
def monitor_file(tmp_path_factory) -> str:
    """A distance-threshold monitor fitted on a short training corridor (a real, cheap monitor)."""
    train = make_pair("corridor-train", "adverse", seed=1, length_m=30.0, descriptor="hog")
    mon, _ = train_monitor([(train.reference, train.query, train.tolerance_m)], kind="threshold", progress=False)
    path = tmp_path_factory.mktemp("monitor") / "threshold.npz"
    mon.save(path)
    return str(path)


@pytest.fixture(scope="module")
def obs(monitor_file):
    from vprfuse.integrity.monitor import load_monitor

    test = make_pair("corridor", "adverse", seed=2, length_m=40.0, descriptor="hog")
    return observe(test.reference, test.query, {"monitor": load_monitor(monitor_file)}, test.tolerance_m)


def test_at_rate_keeps_one_frame_per_period_and_the_odometry_between(obs) -> None:
    thin = at_rate(obs, 1.0)
    assert len(obs) / 11 < len(thin) < len(obs) / 9
    assert np.all(np.diff(thin.times_s) > 0.95)
    keep = np.searchsorted(obs.times_s, thin.times_s)
    np.testing.assert_array_equal(thin.odom_xyyaw, obs.odom_xyyaw[keep])
    for k in obs.verdicts:
        np.testing.assert_array_equal(thin.verdicts[k], obs.verdicts[k][keep])
    np.testing.assert_array_equal(thin.probability, obs.probability[keep])
    assert at_rate(obs, 50.0) is obs
    with pytest.raises(ConfigError, match="rate_hz"):
        at_rate(obs, 0.0)
    with pytest.raises(VprfuseError, match="ascending"):
        obs.subset(np.array([3, 1]))


def test_poor_odometry_has_the_scale_error_and_heading_bias(obs) -> None:
    assert with_odometry(obs, ODOMETRY["good"]) is obs
    poor = with_odometry(obs, ODOMETRY["poor"], seed=4)
    ratio = path_length_m(poor.odom_xyyaw)[-1] / path_length_m(obs.gt_xyyaw)[-1]
    assert ratio == pytest.approx(1.05, abs=0.01)
    # heading error grows by ~0.01 rad per metre driven (the turn-rate error of a loop averages out)
    turned = np.unwrap(poor.odom_xyyaw[:, 2]) - (np.unwrap(obs.gt_xyyaw[:, 2]) - obs.gt_xyyaw[0, 2])
    per_m = np.polyfit(path_length_m(obs.gt_xyyaw), turned, 1)[0]
    assert 0.006 < per_m < 0.014
    np.testing.assert_array_equal(with_odometry(obs, ODOMETRY["poor"], seed=4).odom_xyyaw, poor.odom_xyyaw)


def test_the_registry_stress_set_splits_into_monitor_free_aware_and_oracle() -> None:
    names = policy_set("stress")
    free = {p for p in names if not POLICIES[p].uses_monitor and POLICIES[p].gate != "oracle"}
    assert {"ungated", "robust:cauchy", "robust:dcs", "gnc"} <= free
    assert {"gated", "soft", "gated+cauchy", "topo"} <= {p for p in names if POLICIES[p].uses_monitor}
    assert "topo:vpr" in free  # the topometric filter without the monitor competes on the monitor-free side
    assert "oracle" in names and "gnc" not in policy_set("stress", "causal")
    assert {POLICIES[p].backend for p in names} == {"graph", "topo"}


def test_a_tiny_stress_matrix_ranks_each_cell(obs, tmp_path) -> None:
    cells = stress_matrix(
        {"corridor": obs}, rates_hz=(1.0,), modes=("smooth", "causal"), policies=POLICIES_SMALL, progress=False
    )
    assert [(c.odometry, c.mode) for c in cells] == [
        ("good", "smooth"),
        ("good", "causal"),
        ("poor", "smooth"),
        ("poor", "causal"),
    ]
    for c in cells:
        assert c.inlier_share == pytest.approx(obs.verdicts["oracle"].mean())
        assert ("gnc" in c.metrics) == (c.mode == "smooth")
        free = [p for p in ("ungated", "robust:cauchy", "gnc") if p in c.metrics]
        assert c.best_free in free and c.best_aware in ("gated", "soft")
        assert c.free_m == min(c.metrics[p]["along_track_mean_m"] for p in free)
        assert c.aware_m == min(c.metrics[p]["along_track_mean_m"] for p in ("gated", "soft"))
        assert c.gap_m == pytest.approx(c.free_m - c.aware_m)
        assert c.oracle_m < c.metrics["ungated"]["along_track_mean_m"]
    table = stress_table(cells)
    assert table.count("| corridor (") == len(cells) and all(c.best_free in table for c in cells)
    png = plots.plot_stress_matrix(tmp_path / "stress.png", cells)
    assert png.stat().st_size > 20_000
    with pytest.raises(ConfigError, match="monitor-aware"):
        stress_matrix({"corridor": obs}, rates_hz=(1.0,), policies=("ungated", "oracle"), progress=False)
    with pytest.raises(ConfigError, match="odometry"):
        stress_matrix({"corridor": obs}, odometry=("bumpy",), progress=False)


def test_the_benchmark_runs_on_a_tiny_grid(monitor_file, tmp_path, capsys) -> None:
    from benchmarks import stress_matrix as bench

    out = tmp_path / "stress"
    rc = bench.main(["--quick", "--monitor", monitor_file, "--modes", "smooth", "--out", str(out)])
    assert rc == 0
    assert (out / "stress_matrix.png").stat().st_size > 20_000
    data = json.loads((out / "stress_matrix.json").read_text())
    assert len(data["cells"]) == 4 and data["monitor"] == monitor_file
    assert "| corridor-adverse (40 m)" in (out / "stress_matrix.md").read_text()
    assert bench.main(["--rows", "atlantis"]) == 2
    assert "unknown rows" in capsys.readouterr().err


def test_both_sides_of_a_cell_are_ranked_under_the_same_coverage_rule() -> None:
    def m(err: float, localized: float) -> dict[str, float]:
        return {"along_track_mean_m": err, "localized_fraction": localized}

    free, aware = ["robust:huber", "topo:vpr"], ["soft", "topo"]
    # both sides have a policy localizing half the frames: partial-coverage ones are left out on both
    metrics = {"robust:huber": m(40.0, 1.0), "topo:vpr": m(0.3, 0.4), "soft": m(0.5, 0.9), "topo": m(0.2, 0.4)}
    assert best_pair(metrics, free, aware) == ("robust:huber", "soft")
    # no monitor-aware policy localizes half: both sides rank every candidate, so topo:vpr meets topo
    metrics["soft"] = m(0.5, 0.45)
    assert best_pair(metrics, free, aware) == ("topo:vpr", "topo")
    # the same the other way round, and a NaN error never wins
    metrics = {"robust:huber": m(40.0, 0.3), "topo:vpr": m(float("nan"), 0.0), "soft": m(0.5, 0.9), "topo": m(9, 1)}
    assert best_pair(metrics, free, aware) == ("robust:huber", "soft")
