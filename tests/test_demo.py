"""``vprfuse demo --quick``: the whole product path (worlds -> bags -> extract -> train -> compare -> report)."""

from __future__ import annotations

import json

import pytest

from vprfuse.app.demo import DEMO_MLP, DEMO_POLICIES, HEADLINE_SET, TEST_SETS, run_demo
from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.policies import policy_set


def test_quick_demo_writes_the_report_and_every_comparison(tmp_path, capsys):
    out = tmp_path / "demo"
    result = run_demo(out, quick=True, seed=0, progress=False)
    printed = capsys.readouterr().out
    names = [f"{p}-{c}" for p, c in TEST_SETS]
    for name in names:
        assert f"### {name}" in printed
        metrics = json.loads((out / "compare" / name / "metrics.json").read_text())
        assert set(metrics) == set(DEMO_POLICIES)
        assert (out / "compare" / name / "figures" / "error_cdf.png").exists()
    assert "Experiment 1" in printed and "Experiment 2" in printed
    report = (out / "report.md").read_text()
    assert all(f"## {n}" in report for n in names)
    assert (out / "headline.png").stat().st_size > 10_000
    assert DEMO_POLICIES == policy_set("demo") and HEADLINE_SET in names
    assert "corridor-adverse" in names and "## corridor-adverse" in report
    # bags in both ROS generations (ROS1, ROS2 mcap and sqlite3) were written and read back
    assert list((out / "bags" / "office").glob("*.bag")) and (out / "bags" / "campus" / "campus_reference").is_dir()
    assert list((out / "bags" / "corridor" / "corridor_reference").glob("*.db3"))
    # ground-truth gating bounds accept-everything fusion on every set (the quick monitor itself is barely trained)
    for name in names:
        t = result["tables"][name]
        assert t["oracle"]["along_track_mean_m"] <= t["ungated"]["along_track_mean_m"] + 1e-9
        assert t["oracle"]["localized_fraction"] > 0.9
    # the long-route step: its own comparisons, causal and smoothed, with the topometric policies
    for key in ("campus-long-causal", "campus-long-smooth"):
        assert {"topo", "topo+graph", "gated"} <= set(result["long_route"][key])
        assert (out / "long_route" / key / "metrics.json").exists()
    assert (out / "long_route" / "report.md").exists()
    # every step timed; the monitor is the configuration selection chose, trained directly (no selection table)
    steps = ("worlds", "extract", "train", "compare", "experiments", "long_route")
    assert tuple(result["step_s"]) == steps and all(v >= 0 for v in result["step_s"].values())
    assert not result["training"]["selected"] and result["training"]["layout"] == DEMO_MLP["layout"]
    assert "--select-monitor reruns the selection" in report
    with pytest.raises(VprfuseError, match="already exists"):
        run_demo(out, quick=True, progress=False)


def test_the_long_route_step_describes_its_routes_with_the_demos_descriptor(tmp_path):
    """``vprfuse demo --descriptor X``: the long-route step must use X too (its monitor was trained on X)."""
    from vprfuse.app.demo_long_route import run_long_route
    from vprfuse.datasets.synthetic import make_pair
    from vprfuse.fusion.evaluation.routes import train_route_monitor

    train = make_pair("campus-train", "adverse", seed=1, length_m=40.0, descriptor="sad")
    monitor = train_route_monitor([train], epochs=2)
    tables = run_long_route(tmp_path / "long", monitor, quick=True, seed=0, progress=False, descriptor="sad")
    assert {"campus-long-causal", "campus-long-smooth"} <= set(tables)
    assert all("topo" in t for t in tables.values())
