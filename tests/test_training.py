"""Training: the one entry point, model selection, calibration, the operating point, provenance and refusals.

Small data (40 m synthetic routes, a few epochs): these tests check the mechanisms; the figures on full-size worlds
come from ``benchmarks/eval_monitor.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit

from vprfuse.datasets.synthetic import make_pair
from vprfuse.errors import ConfigError, DataError, MonitorFileError
from vprfuse.fusion.core.observe import observe
from vprfuse.integrity.calibration import (
    Calibration,
    expected_calibration_error,
    fit_calibration,
    threshold_for_precision,
)
from vprfuse.integrity.consistency import odometry_consistency
from vprfuse.integrity.mlp import MLPMonitor
from vprfuse.integrity.monitor import load_monitor
from vprfuse.integrity.precision_recall import acceptance_metrics
from vprfuse.integrity.training import MIN_SAMPLES, train_monitor, training_set


@pytest.fixture(scope="module")
def small_set():
    """Two environments x two conditions of 40 m training routes (HOG): four pairs, about 1,000 rows."""
    pairs, envs = [], []
    for preset in ("office-train", "campus-train"):
        for cond in ("normal", "adverse"):
            p = make_pair(preset, cond, seed=1, length_m=40.0, descriptor="hog")
            pairs.append((p.reference, p.query, p.tolerance_m))
            envs.append(preset.split("-")[0])
    return training_set(pairs, envs)


@pytest.fixture(scope="module")
def auto_monitor(small_set):
    return train_monitor(
        small_set, layout=("48", "odo"), alpha=(1.0,), epochs=(1, 3), target_precision=0.9, seed=0, progress=False
    )


# --- calibration ---------------------------------------------------------------------------------------------------
def _overconfident(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Scores sigmoid(4 z) for matches that are in tolerance with probability sigmoid(z): far too confident."""
    rng = np.random.default_rng(seed)
    z = rng.normal(scale=2.0, size=n)
    y = (rng.random(n) < expit(z)).astype(int)
    return expit(4.0 * z), y


@pytest.mark.parametrize("method", ["platt", "isotonic"])
def test_calibration_fitted_on_one_half_lowers_ece_on_the_other(method):
    s_fit, y_fit = _overconfident(3000, seed=0)
    s_new, y_new = _overconfident(3000, seed=1)
    cal = fit_calibration(s_fit, y_fit, method)
    before, after = expected_calibration_error(s_new, y_new), expected_calibration_error(cal(s_new), y_new)
    assert before > 0.08 and after < 0.5 * before
    if method == "platt":  # strictly increasing: the ranking is kept exactly
        order = np.argsort(s_new)
        assert np.all(np.diff(cal(s_new)[order]) >= 0) and np.all(np.diff(cal(s_new[order])) >= 0)
    meta, arrays = cal.to_state()
    assert np.array_equal(Calibration.from_state(meta, arrays)(s_new), cal(s_new))


def test_isotonic_calibration_is_sklearns():
    from sklearn.isotonic import IsotonicRegression

    s, y = _overconfident(500, seed=2)
    iso = IsotonicRegression(y_min=0.0, y_max=1.0, out_of_bounds="clip").fit(s, y)
    probe = np.linspace(-0.1, 1.1, 301)
    np.testing.assert_allclose(fit_calibration(s, y, "isotonic")(probe), iso.predict(probe), atol=1e-12)


def test_ece_by_hand_and_calibration_needs_both_classes():
    p = np.array([0.05, 0.05, 0.95, 0.95])
    y = np.array([0, 1, 1, 1])
    # bin 0: confidence 0.05, frequency 0.5; bin 9: 0.95 vs 1.0 -> (2 * 0.45 + 2 * 0.05) / 4
    assert expected_calibration_error(p, y) == pytest.approx(0.25)
    with pytest.raises(DataError, match="at least 2 of each"):
        fit_calibration(np.array([0.1, 0.2, 0.9]), np.array([1, 1, 1]))


def test_threshold_for_precision_is_the_lowest_that_reaches_the_target():
    s, y = _overconfident(4000, seed=3)
    op = threshold_for_precision(s, y, 0.9)
    assert op.reached
    m = acceptance_metrics(s >= op.threshold, y)
    assert m["precision"] >= 0.9 and m["recall"] == pytest.approx(op.recall)
    lower = np.max(s[s < op.threshold])  # one more match accepted breaks the target
    assert acceptance_metrics(s >= lower, y)["precision"] < 0.9
    # and on fresh data from the same source the target holds up to sampling noise
    s2, y2 = _overconfident(4000, seed=4)
    assert acceptance_metrics(s2 >= op.threshold, y2)["precision"] > 0.88
    hopeless = threshold_for_precision(np.full(50, 0.5), np.r_[np.ones(10), np.zeros(40)], 0.99)
    assert not hopeless.reached and hopeless.precision == pytest.approx(0.2)


def test_threshold_for_a_lower_inlier_share_keeps_the_precision_on_a_harder_world():
    """Fewer good matches at the same scores: the reweighted threshold still reaches the target there."""
    rng = np.random.default_rng(5)

    def world(share: float, n: int = 20000) -> tuple[np.ndarray, np.ndarray]:
        y = (rng.random(n) < share).astype(int)
        return expit(rng.normal(size=n) + 3.0 * (2 * y - 1)), y  # the same class-conditional scores

    s_easy, y_easy = world(0.8)
    s_hard, y_hard = world(0.25)
    plain = threshold_for_precision(s_easy, y_easy, 0.95)
    robust = threshold_for_precision(s_easy, y_easy, 0.95, inlier_share=0.25)
    assert robust.threshold > plain.threshold and robust.precision >= 0.95
    assert acceptance_metrics(s_hard >= plain.threshold, y_hard)["precision"] < 0.95  # the naive one fails there
    assert acceptance_metrics(s_hard >= robust.threshold, y_hard)["precision"] > 0.94


# --- the auto preset -------------------------------------------------------------------------------------------------
def test_selection_records_every_candidate_and_the_choice_in_the_file(auto_monitor, tmp_path):
    mon, report = auto_monitor
    assert report.folds.startswith("leave one environment out")
    keys = {(c["layout"], c["alpha"], c["epochs"]) for c in report.candidates}
    assert keys == {(lay, 1.0, e) for lay in ("48", "odo") for e in (1, 3)}
    assert all(len(c["ap_folds"]) == 2 for c in report.candidates)  # office and campus held out in turn
    best = max(report.candidates, key=lambda c: c["ap_mean"])
    assert (mon.layout, mon.alpha, mon.epochs) == (best["layout"], best["alpha"], best["epochs"])
    assert "model selection" in str(report) and best["layout"] in str(report)
    loaded = load_monitor(mon.save(tmp_path / "m.npz"))
    assert loaded.training_report["chosen"]["layout"] == mon.layout
    assert len(loaded.training_report["candidates"]) == 4
    assert loaded.training_context["descriptor"] == "hog" and loaded.training_context["layout"] == mon.layout
    assert loaded.training_context["environments"] == ["office", "office", "campus", "campus"]
    X = np.random.default_rng(0).normal(size=(20, mon.n_features))
    assert np.array_equal(loaded.predict_proba(X), mon.predict_proba(X)) and loaded.threshold == mon.threshold


def test_auto_monitor_is_calibrated_and_its_threshold_meets_the_target_on_every_held_out_fold(auto_monitor):
    mon, report = auto_monitor
    cal = report.calibration
    assert mon.calibration_ is not None and cal["method"] == "platt"
    assert mon.threshold == cal["threshold"]
    X = np.random.default_rng(1).normal(size=(30, mon.n_features))
    assert np.allclose(mon.predict_proba(X), mon.calibration_(mon.raw_proba(X)))
    assert np.array_equal(mon.predict(X), mon.predict_proba(X) >= mon.threshold)
    if cal["reached"]:
        for fold in cal["per_fold"]:
            assert fold["precision_at_design_share"] >= 0.9 and fold["design_inlier_share"] <= 0.25
        assert cal["held_out_precision"] >= 0.9
    assert np.isfinite(cal["ece_before"]) and np.isfinite(cal["ece_after"])


def test_paper_preset_is_the_papers_configuration(small_set):
    mon, report = train_monitor(small_set, preset="paper", epochs=1, progress=False)
    defaults = MLPMonitor().get_params()
    params = mon.get_params()
    assert params.pop("epochs") == 1 and params.pop("progress") is False
    assert params == {**{k: v for k, v in defaults.items() if k not in ("epochs", "progress")}, "alpha": 3.0}
    assert mon.layout == "192" and mon.threshold == 0.5 and mon.calibration_ is None and not report.candidates
    with pytest.raises(ConfigError, match="auto"):
        train_monitor(small_set, preset="paper", target_precision=0.9, progress=False)
    with pytest.raises(ConfigError, match="apply to kind 'mlp'"):
        train_monitor(small_set, "svm", layout="48", progress=False)


# --- refusals and provenance -----------------------------------------------------------------------------------------
def test_training_refuses_one_class_data_and_too_few_samples():
    p = make_pair("office-train", "normal", seed=1, length_m=40.0, descriptor="hog")
    with pytest.raises(DataError, match=r"0 out; at least 50 samples with 5 of each class"):
        train_monitor([(p.reference, p.query, 1e3)], progress=False)  # every match "in tolerance"
    few = p.query.subset(np.arange(MIN_SAMPLES - 1))
    with pytest.raises(DataError, match=f"training: {MIN_SAMPLES - 1} samples"):
        train_monitor([(p.reference, few, p.tolerance_m)], progress=False)
    with pytest.raises(DataError, match="each class"):
        MLPMonitor(layout="distance", progress=False).fit(np.zeros((40, 1)), np.ones(40))
    with pytest.raises(DataError, match="at least 10 rows"):
        MLPMonitor(layout="distance", progress=False).fit(np.zeros((3, 1)), np.array([0, 1, 0]))


def test_monitors_know_their_descriptor_and_unrecorded_ones_are_refused(auto_monitor, small_set):
    mon, _ = auto_monitor
    ref, qry, tol = small_set.pairs[1]
    observe(ref, qry, {"monitor": mon}, tol)  # recorded and matching: fine
    bare = MLPMonitor(layout="48", epochs=1, progress=False).fit(small_set.features("48"), small_set.labels)
    with pytest.raises(MonitorFileError, match="no record of the descriptor"):
        observe(ref, qry, {"monitor": bare}, tol)
    observe(ref, qry, {"monitor": bare}, tol, allow_unrecorded=True)
    other = qry.subset(np.arange(len(qry)))
    other.metadata["descriptor"] = "sad"
    with pytest.raises(MonitorFileError, match="trained on 'hog'"):
        observe(ref, other, {"monitor": mon}, tol)


# --- odometry consistency ------------------------------------------------------------------------------------------
def test_odometry_consistency_is_zero_for_consistent_matches_large_for_a_wrong_one_and_causal():
    ref = np.column_stack([0.5 * np.arange(200), np.zeros(200), np.zeros(200)])
    odom = np.column_stack([0.5 * np.arange(100), np.zeros(100), np.zeros(100)])  # same steps, own frame
    # the query's own frame is rotated and shifted: only relative motion matters
    rot = np.column_stack([10 + odom[:, 1], -3 + odom[:, 0], np.full(100, np.pi / 2)])
    idx = np.arange(100) + 20
    f = odometry_consistency(idx, ref, rot, tolerance_m=0.5)
    assert f.shape == (100, 6)
    assert np.allclose(f[60:], 0.0, atol=1e-9)  # every look-back lands on a consistent match
    assert np.allclose(f[0], np.log(51.0))  # nothing behind the first query: the cautious cap
    wrong = idx.copy()
    wrong[80] = 190
    g = odometry_consistency(wrong, ref, rot, tolerance_m=0.5)
    assert np.all(g[80] > np.log1p(10.0))
    assert np.array_equal(g[:80], f[:80])  # causal: a later match never changes earlier features


# --- the same monitor on every machine -----------------------------------------------------------------------------
_TRAIN_SCRIPT = """
import sys
from vprfuse.datasets.synthetic import make_pair
from vprfuse.integrity.training import train_monitor, training_set

pairs, envs = [], []
for preset in ("office-train", "campus-train"):
    for cond in ("normal", "adverse"):
        p = make_pair(preset, cond, seed=1, length_m=40.0, descriptor="hog")
        pairs.append((p.reference, p.query, p.tolerance_m))
        envs.append(preset.split("-")[0])
ts = training_set(pairs, envs)
mon, _ = train_monitor(
    ts, layout=("48", "odo"), alpha=(1.0,), epochs=(1, 3), target_precision=0.9, seed=0, progress=False
)
mon.save(sys.argv[1])
"""


def test_training_gives_the_same_file_with_avx2_kernels_on_one_thread(tmp_path):
    """The default kernels (AVX-512 where the CPU has it, every core) and AVX2-only torch and OpenBLAS kernels on
    one thread: the saved monitors are identical byte for byte (weights, calibration, threshold, history)."""
    import os
    import subprocess
    import sys

    files = []
    for name, env in (
        ("default", {}),
        ("avx2", {"ATEN_CPU_CAPABILITY": "avx2", "OPENBLAS_CORETYPE": "Haswell", "OMP_NUM_THREADS": "1"}),
    ):
        base = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", "OPENBLAS_CORETYPE")}
        out = tmp_path / f"{name}.npz"
        proc = subprocess.run(
            [sys.executable, "-c", _TRAIN_SCRIPT, str(out)], env=base | env, capture_output=True, text=True, timeout=600
        )
        assert proc.returncode == 0, proc.stderr
        files.append(out.read_bytes())
    assert files[0] == files[1]
    mon = load_monitor(tmp_path / "default.npz")
    assert mon.calibration_ is not None and 0.0 < mon.threshold < 1.0  # a calibrated monitor, not a trivial one
