"""``vprfuse demo --quick``: the whole product path (worlds -> bags -> extract -> train -> compare -> report)."""

from __future__ import annotations

import json

import pytest

from vprfuse.errors import VprfuseError
from vprfuse.fusion.app.demo import DEMO_POLICIES, TEST_SETS, run_demo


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
    # bags in both ROS generations were written and read back
    assert list((out / "bags" / "office").glob("*.bag")) and (out / "bags" / "campus" / "campus_reference").is_dir()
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
    with pytest.raises(VprfuseError, match="already exists"):
        run_demo(out, quick=True, progress=False)
