"""Experiments 1 and 2 on small hand-built sets: mission logic, seeding, Exp-2 numbers by hand, tables."""

from __future__ import annotations

import numpy as np
import pytest

from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.hoq import localize_hoq_reference
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.evaluation.experiments import (
    ExperimentSet,
    Mission,
    draw_mission,
    evaluate_localizers,
    exp1_table,
    exp2_table,
    experiment_1_from_observations,
    experiment_2_from_observations,
    format_markdown,
    mission_set,
    run_mission,
    truncate_sets,
)

SPACING = 0.05  # m between frames: 10 Hz at 0.5 m/s


def _line_obs(n: int = 1200, wrong: dict[int, int] | None = None, **verdicts: np.ndarray) -> VPRObservations:
    """Reference and query on the same straight line, frame i at x = 0.05 i; matches correct except ``wrong``."""
    x = SPACING * np.arange(n)
    pose = np.column_stack([x, np.zeros(n), np.zeros(n)])
    m = np.arange(n)
    for q, r in (wrong or {}).items():
        m[q] = r
    return VPRObservations(
        times_s=0.1 * np.arange(n),
        odom_xyyaw=pose,
        match_index=m,
        match_distance=np.full(n, 0.5),
        ref_xyyaw=pose,
        tolerance_m=0.5,
        verdicts=verdicts,
        gt_xyyaw=pose,
    )


def _mission(ref_start: int = 200, length_frames: int = 100, n: int = 1200) -> Mission:
    return Mission(
        set_name="line",
        length_m=length_frames * SPACING,
        iteration=0,
        draws=1,
        ref_start=ref_start,
        ref_end=ref_start + length_frames,
        qry_start=ref_start,
        qry_end=ref_start + length_frames,
        band=(ref_start - 10, ref_start + length_frames + 2),
        impossible=False,
        mission_length_m=length_frames * SPACING,
    )


# ---------------------------------------------------------------------------------------------------------------------
# Experiment 1
# ---------------------------------------------------------------------------------------------------------------------
def test_draw_mission_band_and_query_frames() -> None:
    data = mission_set("line", _line_obs(), ["vpr"])
    rng = np.random.default_rng(1)
    for _ in range(30):
        ms = draw_mission(data, 10.0, rng)
        assert 100 <= ms.ref_start < 1200 - 1 - 202  # idx(s_end - 10.1 m) = 1199 - 202, upper bound exclusive
        assert ms.ref_end == ms.ref_start + 200
        # band: 0.5 m (10 frames) behind the start up to 0.1 m (2 frames) beyond the goal, hi exclusive
        assert ms.band == (ms.ref_start - 10, ms.ref_end + 2)
        assert (ms.qry_start, ms.qry_end) == (ms.ref_start, ms.ref_end)  # query retraces the reference
        assert ms.mission_length_m == pytest.approx(10.0) and not ms.impossible and ms.draws == 1


def test_correct_matches_arrive_just_beyond_goal() -> None:
    obs = _line_obs()
    ms = _mission()
    out = run_mission(ms, obs.match_index, np.ones(len(obs), bool), mission_set("l", obs, []).s_qry)
    assert out["goal_found"] and out["arrival_index"] == ms.ref_end + 2  # first match at/after goal + 0.1 m
    assert out["goal_error_m"] == pytest.approx(0.1) and out["success"]


def test_rejected_goal_frames_overshoot_and_fail() -> None:
    obs = _line_obs()
    s_qry = mission_set("l", obs, []).s_qry
    ms = _mission()
    acc = np.ones(len(obs), bool)
    acc[ms.ref_end : ms.ref_end + 12] = False  # frames up to 0.6 m past the goal rejected
    out = run_mission(ms, obs.match_index, acc, s_qry)
    assert out["arrival_index"] == ms.ref_end + 12
    assert out["goal_error_m"] == pytest.approx(0.6) and not out["success"]
    acc[ms.ref_end : ms.ref_end + 9] = True
    acc[ms.ref_end : ms.ref_end + 9] = False  # 0.45 m: still within the 0.5 m assessment tolerance
    acc[ms.ref_end + 9 :] = True
    out = run_mission(ms, obs.match_index, acc, s_qry)
    assert out["goal_error_m"] == pytest.approx(0.45) and out["success"]


def test_wrong_match_behind_start_or_far_ahead_triggers_arrival() -> None:
    ms = _mission()
    behind = _line_obs(wrong={ms.qry_start: ms.ref_start - 11})  # just outside the 0.5 m behind the start
    s_qry = mission_set("l", behind, []).s_qry
    out = run_mission(ms, behind.match_index, np.ones(len(behind), bool), s_qry)
    assert out["arrival_index"] == ms.qry_start and out["goal_error_m"] == pytest.approx(ms.mission_length_m)
    inside = _line_obs(wrong={ms.qry_start: ms.ref_start - 10})  # inside the band: not an arrival
    assert run_mission(ms, inside.match_index, np.ones(len(inside), bool), s_qry)["arrival_index"] == ms.ref_end + 2
    ahead = _line_obs(wrong={ms.qry_start + 30: 900})
    out = run_mission(ms, ahead.match_index, np.ones(len(ahead), bool), s_qry)
    assert out["arrival_index"] == ms.qry_start + 30 and out["goal_error_m"] == pytest.approx(5.0 - 1.5)


def test_never_arriving_mission() -> None:
    obs = _line_obs()
    out = run_mission(_mission(), obs.match_index, np.zeros(len(obs), bool), mission_set("l", obs, []).s_qry)
    assert not out["goal_found"] and out["arrival_index"] == -1 and np.isnan(out["goal_error_m"])
    assert not out["success"]


def test_impossible_mission_flag_and_redraws() -> None:
    n = 1200
    wrong = {q: 0 for q in range(n)}  # every match 50 m off: nothing is in tolerance anywhere
    data = mission_set("line", _line_obs(wrong=wrong), ["vpr"])
    ms = draw_mission(data, 5.0, np.random.default_rng(0), max_draws=7)
    assert ms.impossible and ms.draws == 7
    # in tolerance only near one goal: possible exactly when the goal lies within 0.5 m of it
    wrong = {q: 0 for q in range(n) if not 600 <= q <= 605}
    data = mission_set("line", _line_obs(wrong=wrong), ["vpr"])
    ms = draw_mission(data, 5.0, np.random.default_rng(0), max_draws=1)
    assert ms.impossible == (abs(ms.qry_end - 602.5) > 12.5)


def test_experiment1_deterministic_and_table_by_hand() -> None:
    n = 1200
    every_20 = np.arange(n) % 20 == 0  # accepts one frame per metre
    obs = _line_obs(n, vpr=np.ones(n, bool), sparse=every_20, none=np.zeros(n, bool))
    methods = ("vpr", "sparse", "none")
    res = experiment_1_from_observations({"line": obs}, methods, (5.0, 10.0), iterations=6, seed=3)
    again = experiment_1_from_observations({"line": obs}, methods, (5.0, 10.0), iterations=6, seed=3)
    other = experiment_1_from_observations({"line": obs}, methods, (5.0, 10.0), iterations=6, seed=4)
    assert res.missions == again.missions
    assert [(r["method"], r["arrival_index"]) for r in res.records] == [
        (r["method"], r["arrival_index"]) for r in again.records
    ]
    assert [m.ref_start for m in res.missions] != [m.ref_start for m in other.missions]
    assert len(res.missions) == 12 and len(res.records) == 36

    # by hand: vpr arrives 0.1 m past every goal; "sparse" at the first multiple of 20 frames >= goal + 2 frames
    sparse_err = []
    for ms in res.missions:
        q = int(np.ceil((ms.ref_end + 2) / 20) * 20)
        sparse_err.append((q - ms.ref_end) * SPACING)
    sparse_err = np.array(sparse_err)
    rows = {r["metric"]: r for r in exp1_table(res)}
    assert rows["M.C. (%)"]["vpr"] == 100.0 and rows["Mean (m)"]["vpr"] == pytest.approx(0.1)
    assert rows["M.C. (%)"]["sparse"] == pytest.approx(100.0 * np.mean(sparse_err < 0.5))
    assert rows["Mean (m)"]["sparse"] == pytest.approx(sparse_err.mean())
    assert rows["Maximum (m)"]["sparse"] == pytest.approx(sparse_err.max())
    assert rows["M.C. (%)"]["none"] == 0.0 and np.isnan(rows["Mean (m)"]["none"])
    by_len = exp1_table(res, by="length")
    assert [r["group"] for r in by_len[::4]] == ["5.0", "10.0"]
    md = format_markdown(exp1_table(res))
    assert "| VPR |" in md and "–" in md and md.count("\n") == 5


def test_experiment1_rejects_too_short_reference() -> None:
    with pytest.raises(VprfuseError, match="too short"):
        experiment_1_from_observations({"line": _line_obs(300)}, ["vpr"], (50.0,), iterations=1)


def test_truncate_sets_drops_last_five_metres() -> None:
    n = 400  # a 20 m line; the query runs 0.5 m further than the reference
    x = SPACING * np.arange(n)
    pose = np.column_stack([x, np.zeros(n), np.zeros(n)])
    desc = np.eye(n, 8, dtype=np.float32)
    ref = Traverse(times_s=np.arange(n) * 0.1, odom_xyyaw=pose, gt_xyyaw=pose, descriptors=desc)
    qpose = np.column_stack([SPACING * np.arange(n + 10), np.full(n + 10, 0.01), np.zeros(n + 10)])
    qry = Traverse(times_s=np.arange(n + 10) * 0.1, odom_xyyaw=qpose, gt_xyyaw=qpose)
    ref_t, qry_t = truncate_sets(ref, qry, 5.0)
    assert len(ref_t) == 300  # s_end = 19.95 m; nearest to 14.95 m is frame 299
    assert len(qry_t) == 300 and qry_t.gt_xyyaw[-1, 0] == pytest.approx(ref_t.gt_xyyaw[-1, 0])


# ---------------------------------------------------------------------------------------------------------------------
# Experiment 2
# ---------------------------------------------------------------------------------------------------------------------
def _exp2_obs(n_wrong: bool) -> VPRObservations:
    """test_metrics' worked example: 0.5 m spacing, queries 10..13 matched 20 m ahead with the smallest distance."""
    n_ref, n = 60, 40
    ref = np.column_stack([0.5 * np.arange(n_ref), np.zeros(n_ref), np.zeros(n_ref)])
    gt = np.column_stack([0.5 * np.arange(n), np.zeros(n), np.zeros(n)])
    m, d = np.arange(n), np.full(n, 0.5)
    if n_wrong:
        m[10:14], d[10:14] = 50, 0.1
    reject = np.zeros(n, bool)
    reject[10:14] = n_wrong
    return VPRObservations(
        times_s=0.1 * np.arange(n),
        odom_xyyaw=gt,
        match_index=m,
        match_distance=d,
        ref_xyyaw=ref,
        tolerance_m=0.5,
        verdicts={"monitor": ~reject},
        gt_xyyaw=gt,
    )


def test_experiment2_pooled_numbers_by_hand() -> None:
    sets = {"bad": _exp2_obs(True), "clean": _exp2_obs(False)}
    res = experiment_2_from_observations(sets, ("vpr", "monitor"), history_m=1.5, start_m=3.0)
    # per set (see test_metrics): bad/vpr precision 31/33, bad/monitor 31/32; the clean set is perfect (33/33)
    assert res.per_set["bad"]["vpr"]["precision"] == pytest.approx(31 / 33)
    assert res.per_set["bad"]["monitor"]["precision"] == pytest.approx(31 / 32)
    agg = res.aggregate
    assert agg["vpr"]["precision"] == pytest.approx(64 / 66) and agg["vpr"]["recall"] == 1.0
    assert agg["monitor"]["precision"] == pytest.approx(64 / 65) and agg["monitor"]["recall"] == 1.0
    assert agg["vpr"]["along_track_mean_m"] == pytest.approx((4 * 20 + 19.5 + 19 + 18.5) / 66)
    assert agg["monitor"]["along_track_max_m"] == 0.0 and agg["monitor"]["n_localized"] == 65
    rows = exp2_table(res)
    assert [r["metric"] for r in rows] == ["Mean (m)", "Median (m)", "Maximum (m)", "Precision (%)", "Recall (%)"]
    assert rows[3]["vpr"] == pytest.approx(100 * 64 / 66)
    assert len(exp2_table(res, which="pr", by="set")) == 4
    md = format_markdown(exp2_table(res, which="error"), digits=3)
    assert md.splitlines()[0] == "| | | VPR | Ours |" and "20.000" in md


def test_evaluate_localizers_hook_on_same_sets() -> None:
    sets = {"bad": _exp2_obs(True), "clean": _exp2_obs(False)}

    def perfect(obs: VPRObservations) -> Estimate:
        return Estimate(times_s=obs.times_s, xyyaw=obs.gt_xyyaw.copy(), localized=np.ones(len(obs), bool))

    def hoq_vpr(obs: VPRObservations) -> Estimate:
        return localize_hoq_reference(obs, gate="vpr", start_m=3.0)

    res = evaluate_localizers(sets, {"perfect": perfect, "hoq": hoq_vpr}, start_m=3.0)
    assert res.columns == ("perfect", "hoq")
    assert res.aggregate["perfect"]["along_track_max_m"] == 0.0 and res.aggregate["perfect"]["ape_max_m"] == 0.0
    assert res.aggregate["perfect"]["localized_fraction"] == 1.0
    ref = experiment_2_from_observations(sets, ("vpr",), start_m=3.0)
    for key in ("along_track_mean_m", "precision", "recall", "strict_precision"):
        assert res.aggregate["hoq"][key] == pytest.approx(ref.aggregate["vpr"][key])
    with pytest.raises(VprfuseError, match="clash"):
        experiment_2_from_observations(sets, ("vpr",), localizers={"vpr": perfect})


# ---------------------------------------------------------------------------------------------------------------------
# from traverses
# ---------------------------------------------------------------------------------------------------------------------
def _traverse_set(seed: int = 0) -> ExperimentSet:
    """A 40 m line with random unit descriptors; the query sees them with noise, and every 25th frame aliased."""
    rng = np.random.default_rng(seed)
    n = 800
    x = SPACING * np.arange(n)
    pose = np.column_stack([x, np.zeros(n), np.zeros(n)])
    desc = rng.normal(size=(n, 16))
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    qdesc = desc + 0.05 * rng.normal(size=desc.shape)
    alias = np.arange(n) % 25 == 7
    qdesc[alias] = desc[(np.flatnonzero(alias) + 300) % n]  # exact copies of places 15 m away: distance ~0
    ref = Traverse(times_s=0.1 * np.arange(n), odom_xyyaw=pose, gt_xyyaw=pose, descriptors=desc.astype(np.float32))
    qry = Traverse(times_s=0.1 * np.arange(n), odom_xyyaw=pose, gt_xyyaw=pose, descriptors=qdesc.astype(np.float32))
    return ExperimentSet(reference=ref, query=qry, tolerance_m=0.5)


def test_experiments_from_traverses_with_threshold_monitor() -> None:
    from vprfuse.fusion.evaluation.experiments import build_observations, experiment_1, experiment_2
    from vprfuse.integrity.thresholds import ThresholdMonitor

    s = _traverse_set()
    # aliased queries match their copy at distance ~0; the honest ones sit near 0.2 (noise 0.05 in 16-d)
    monitors = {"np": ThresholdMonitor(0.1), "nr": ThresholdMonitor(1.0)}
    obs = build_observations(s.reference, s.query, monitors, s.tolerance_m)
    alias = np.arange(len(obs)) % 25 == 7
    assert np.all(obs.match_index[~alias] == np.arange(len(obs))[~alias])
    assert np.all(obs.verdicts["oracle"] == ~alias)
    assert np.array_equal(obs.verdicts["np"], obs.match_distance <= 0.1)  # Experiment 2 compares inclusively
    res2 = experiment_2({"line": s}, monitors, start_m=3.0)
    assert res2.columns == ("vpr", "np", "nr")
    assert res2.aggregate["vpr"]["along_track_max_m"] > 10.0  # HoQ picks the aliased distance-0 matches
    res1 = experiment_1({"line": s}, monitors, slice_lengths_m=(5.0,), iterations=4, seed=0)
    assert len(res1.records) == 12 and res1.table()[0]["metric"] == "M.C. (%)"
