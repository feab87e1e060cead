"""Output writing: a run's folder appears whole or not at all."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vprfuse.app.outputs import atomic_output_dir, write_csv, write_json
from vprfuse.errors import VprfuseError
from vprfuse.fileio import MARKER
from vprfuse.fusion.evaluation.compare import markdown_table


def test_interrupted_run_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt), atomic_output_dir(out) as tmp:
        (tmp / "frames.csv").write_text("half")
        raise KeyboardInterrupt
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_existing_output_refused_unless_forced_and_replaced_whole(tmp_path):
    out = tmp_path / "run"
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("first")
    with pytest.raises(VprfuseError, match="already exists"), atomic_output_dir(out):
        pass
    with atomic_output_dir(out, force=True) as tmp:
        (tmp / "b.txt").write_text("second")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.txt"]


def test_json_and_csv_are_readable_by_other_tools(tmp_path):
    p = write_json(tmp_path / "m.json", {"a": np.float64(1.5), "b": float("nan"), "c": np.arange(3)})
    assert json.loads(p.read_text()) == {"a": 1.5, "b": None, "c": [0, 1, 2]}
    c = write_csv(tmp_path / "f.csv", {"t": [0.0, 0.1], "ok": np.array([True, False]), "e": [float("nan"), 2.0]})
    assert c.read_text().splitlines() == ["t,ok,e", "0.0,1,", "0.1,0,2.0"]
    table = markdown_table({"gated": {"x": 0.5, "y": math.nan}}, ["x", "y"])
    assert table.splitlines()[-1] == "| gated | 0.500 | – |"


@pytest.fixture(scope="module")
def comparison():
    from vprfuse.datasets.synthetic import make_pair
    from vprfuse.fusion.core.observe import observe
    from vprfuse.fusion.evaluation.compare import compare

    pair = make_pair("office", "adverse", seed=4, length_m=25.0, descriptor="hog")
    obs = observe(pair.reference, pair.query, None, pair.tolerance_m, progress=False)
    return compare(obs, ("ungated", "oracle"), progress=False)


def test_compare_folder_holds_every_policys_frames_and_the_ground_truth(comparison, tmp_path):
    import csv

    from vprfuse.app.outputs import FRAMES_COLUMNS, write_comparison

    out = write_comparison(tmp_path / "cmp", comparison)

    n = len(comparison.obs)
    with (out / "frames.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["policy", *FRAMES_COLUMNS]
    assert [r["policy"] for r in rows] == ["ungated"] * n + ["oracle"] * n
    for k, result in enumerate(comparison.results.values()):
        block = rows[k * n : (k + 1) * n]
        np.testing.assert_array_equal([r["localized"] == "1" for r in block], result.estimate.localized)
        np.testing.assert_array_equal([r["evaluated"] == "1" for r in block], result.evaluated)
        errs = np.array([float(r["position_error_m"] or "nan") for r in block])
        scored = result.evaluated & result.estimate.localized
        rmse = float(np.sqrt(np.mean(errs[scored] ** 2)))
        assert rmse == pytest.approx(result.metrics["ape_rmse_m"], rel=1e-12)
    gt = np.loadtxt(out / "ground_truth.tum")
    assert gt.shape == (n, 8)
    np.testing.assert_allclose(gt[:, 1:3], comparison.obs.gt_xyyaw[:, :2], atol=1e-9)
    metrics = json.loads((out / "metrics.json").read_text())
    window = metrics["ungated"]["scoring_window"]
    assert window["first_frame"] == int(np.argmax(comparison.results["ungated"].evaluated)) > 0
    assert window["n_frames"] == int(comparison.results["ungated"].evaluated.sum()) < n
    assert "rpe_10m_rmse_m" in metrics["ungated"] and "rpe_100m_rmse_m" in metrics["ungated"]
    assert (out / "figures" / "error_trajectory.png").stat().st_size > 1000


def test_smooth_folder_holds_the_ground_truth_and_its_window(comparison, tmp_path):
    from vprfuse.app.outputs import write_smooth

    result = comparison.results["ungated"]
    out = write_smooth(tmp_path / "run", comparison.obs, result)
    assert np.loadtxt(out / "ground_truth.tum").shape == (len(comparison.obs), 8)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["scoring_window"]["all_frames"] is False and "10 m" in doc["scoring_window"]["rule"]
    assert (out / "figures" / "error_trajectory.png").is_file()
