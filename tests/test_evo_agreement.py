"""evo's own APE and RPE on the files a run folder holds give vprfuse's figures for the same scoring window."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync
from evo.tools import file_interface

from vprfuse.app.outputs import write_comparison
from vprfuse.datasets.synthetic import make_pair
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.evaluation.compare import compare

POLICIES = ("ungated", "oracle", "ekf-chi2+rts")


def _run(tmp_path: Path, all_frames: bool) -> tuple[Path, dict]:
    pair = make_pair("office", "adverse", seed=4, length_m=30.0, descriptor="hog")
    obs = observe(pair.reference, pair.query, None, pair.tolerance_m, progress=False)
    comp = compare(obs, POLICIES, progress=False, all_frames=all_frames)
    out = write_comparison(tmp_path / ("all" if all_frames else "paper"), comp)
    return out, json.loads((out / "metrics.json").read_text())


def _evo_pair(out: Path, policy: str, t_min: float | None = None):
    gt = file_interface.read_tum_trajectory_file(str(out / "ground_truth.tum"))
    est = file_interface.read_tum_trajectory_file(str(out / "trajectories" / f"{policy.replace('+', '_')}.tum"))
    if t_min is not None:  # the recorded window's start, as a user would crop it
        gt.reduce_to_time_range(t_min, None)
        est.reduce_to_time_range(t_min, None)
    return sync.associate_trajectories(gt, est, max_diff=1e-6)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    root = tmp_path_factory.mktemp("evo")
    return {"all": _run(root, True), "paper": _run(root, False)}


@pytest.mark.parametrize("policy", POLICIES)
def test_evo_ape_on_written_files_equals_ape_rmse_with_score_all_frames(runs, policy):
    out, metrics = runs["all"]
    assert metrics[policy]["scoring_window"]["all_frames"] is True
    gt, est = _evo_pair(out, policy)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((gt, est))
    rmse = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    assert gt.num_poses == round(metrics[policy]["localized_fraction"] * metrics[policy]["scoring_window"]["n_frames"])
    assert rmse == pytest.approx(metrics[policy]["ape_rmse_m"], rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("policy", ("ungated", "ekf-chi2+rts"))
def test_evo_ape_in_the_recorded_paper_window_equals_ape_rmse(runs, policy):
    out, metrics = runs["paper"]
    window = metrics[policy]["scoring_window"]
    assert window["all_frames"] is False and window["first_frame"] > 0
    gt, est = _evo_pair(out, policy, t_min=window["first_time_s"])
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((gt, est))
    assert ape.get_statistic(evo_metrics.StatisticsType.rmse) == pytest.approx(
        metrics[policy]["ape_rmse_m"], rel=1e-6, abs=1e-6
    )
    # the paper's window scores fewer frames than evo's whole-file default, so the figures differ
    full_gt, full_est = _evo_pair(out, policy)
    assert full_gt.num_poses > gt.num_poses


@pytest.mark.parametrize("policy", ("ungated", "ekf-chi2+rts"))
def test_evo_rpe_per_10_m_equals_rpe_10m_rmse(runs, policy):
    out, metrics = runs["all"]
    gt, est = _evo_pair(out, policy)
    rpe = evo_metrics.RPE(
        evo_metrics.PoseRelation.translation_part,
        delta=10.0,
        delta_unit=evo_metrics.Unit.meters,
        all_pairs=False,
        pairs_from_reference=True,
    )
    rpe.process_data((gt, est))
    figure = metrics[policy]["rpe_10m_rmse_m"]
    assert np.isfinite(figure) and len(rpe.error) >= 2
    assert rpe.get_statistic(evo_metrics.StatisticsType.rmse) == pytest.approx(figure, rel=1e-6, abs=1e-6)
    # a 30 m query has no 100 m pair: said as not-a-number, not as zero
    assert metrics[policy]["rpe_100m_rmse_m"] is None
