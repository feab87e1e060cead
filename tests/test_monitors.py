"""The integrity monitors: MLP, SVM, naive thresholds (docs/paper.md §3-§5), the shared interface and file format."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.preprocessing import StandardScaler

from vprfuse.errors import MonitorFileError, VprfuseError
from vprfuse.integrity.features import LAYOUTS
from vprfuse.integrity.mlp import MLPMonitor, build_network, weighted_mse
from vprfuse.integrity.monitor import Monitor, load_monitor
from vprfuse.integrity.svm import SVMMonitor
from vprfuse.integrity.thresholds import (
    NaiveThresholds,
    ThresholdMonitor,
    calibrate_naive_thresholds,
)


def _toy(n: int = 160, width: int = 48, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rows whose label depends on the first two columns (learnable), other columns noise."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, width))
    y = (X[:, 0] + 0.5 * X[:, 1] > 0).astype(np.int64)
    return X, y


def _svm_toy(n: int = 300, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = np.c_[rng.gamma(2.0, size=n), rng.uniform(size=n)]
    y = (X[:, 0] * X[:, 1] + 0.3 * rng.normal(size=n) > 0.8).astype(np.int64)
    return X, y


def _quick_mlp(**kw) -> MLPMonitor:
    params = {"layout": "48", "lr": 1e-3, "epochs": 8, "progress": False}
    params.update(kw)
    return MLPMonitor(**params)


# --- MLP ---------------------------------------------------------------------------------------------------------
def test_weighted_loss_equals_hand_computation_and_authors_form():
    p = torch.tensor([0.9, 0.2, 0.6, 0.3])
    y = torch.tensor([1.0, 0.0, 0.0, 1.0])
    # Eq. 1 by hand, alpha = 3: (0.1^2 + 3*0.2^2 + 3*0.6^2 + 0.7^2) / 4
    expected = (0.01 + 3 * 0.04 + 3 * 0.36 + 0.49) / 4
    assert float(weighted_mse(p, y, 3.0)) == pytest.approx(expected, rel=1e-6)
    # the authors' WeightedMSELoss(weight_fp = alpha - 1)
    authors = torch.mean((y - p) ** 2) + 2.0 * torch.mean(torch.clamp(y - p, max=0) ** 2)
    assert float(weighted_mse(p, y, 3.0)) == pytest.approx(float(authors), rel=1e-6)
    assert float(weighted_mse(p, y, 1.0)) == pytest.approx(float(torch.mean((y - p) ** 2)), rel=1e-6)


def test_network_matches_the_authors_layout():
    net = build_network(192)
    assert sum(p.numel() for p in net.parameters()) == 74_369
    kinds = [type(m).__name__ for m in net]
    assert kinds[0] == "Linear" and kinds[-1] == "Sigmoid"
    assert kinds.count("Linear") == 5 and kinds.count("Dropout") == 4


def test_mlp_training_is_deterministic_for_a_seed_and_leaves_global_state():
    X, y = _toy()
    torch.manual_seed(123)
    rng_before = torch.get_rng_state()
    threads_before = torch.get_num_threads()
    a = _quick_mlp(seed=7).fit(X, y)
    assert torch.equal(torch.get_rng_state(), rng_before)
    assert torch.get_num_threads() == threads_before
    b = _quick_mlp(seed=7).fit(X, y)
    c = _quick_mlp(seed=8).fit(X, y)
    sa, sb, sc = (m.network_.state_dict() for m in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    assert np.array_equal(a.predict_proba(X), b.predict_proba(X))
    assert a.history_["loss"] == b.history_["loss"]


def test_mlp_learns_and_predicts_consistently():
    X, y = _toy(n=240)
    mon = _quick_mlp(epochs=25, batching="shuffle", seed=0).fit(X, y)
    p = mon.predict_proba(X)
    assert p.shape == (240,) and p.dtype == np.float64 and np.all((p >= 0) & (p <= 1))
    assert np.mean(mon.predict(X) == y) > 0.9
    assert mon.history_["loss"][-1] < mon.history_["loss"][0]
    assert np.array_equal(mon.predict(X, threshold=0.8), p >= 0.8)
    assert np.array_equal(mon.predict(X), p >= 0.5)


def test_mlp_scaler_follows_sklearn_semantics():
    X, y = _toy(n=50)
    X[:, 3] = 2.5  # constant column: scale 1, not 0
    mon = _quick_mlp(epochs=1).fit(X, y)
    ref = StandardScaler().fit(X)
    assert np.array_equal(mon.scaler_mean_, ref.mean_) and np.array_equal(mon.scaler_scale_, ref.scale_)
    assert mon.scaler_scale_[3] == 1.0
    assert isinstance(mon.scaler_mean_, np.ndarray)


def test_authors_batching_keeps_consecutive_batches_within_blocks():
    mon = _quick_mlp(batch_size=8)
    groups = np.array([0] * 10 + [1] * 13)
    batches, val = mon._batches(23, groups, np.random.default_rng(0))
    assert val.size == 0
    as_sets = sorted(tuple(b) for b in batches)
    expected = [tuple(range(0, 8)), (8, 9), tuple(range(10, 18)), tuple(range(18, 23))]
    assert as_sets == sorted(expected)
    # batch-level validation split: whole batches held out, per block
    mon = _quick_mlp(batch_size=2, validation_fraction=0.25)
    batches, val = mon._batches(16, None, np.random.default_rng(1))
    assert len(batches) == 6 and val.size == 4
    assert np.array_equal(np.sort(np.concatenate(batches + [val])), np.arange(16))
    assert all(b.size == 2 and b[1] == b[0] + 1 for b in batches)


def test_mlp_validation_and_early_stopping():
    X, y = _toy(n=120)
    mon = _quick_mlp(epochs=40, validation_fraction=0.25, early_stopping=True, patience=2, lr=3e-3).fit(X, y)
    h = mon.history_
    assert len(h["val_loss"]) == len(h["loss"]) and h["n_val"] > 0 and h["n_train"] + h["n_val"] == 120
    best = h["best_epoch"]
    assert h["val_loss"][best] == min(h["val_loss"])
    assert len(h["loss"]) <= 40
    with pytest.raises(VprfuseError, match="early_stopping"):
        MLPMonitor(early_stopping=True)


def test_mlp_saved_and_reloaded_predicts_bitwise_identically(tmp_path):
    X, y = _toy()
    mon = _quick_mlp(alpha=6.0, seed=3).fit(X, y)
    path = mon.save(tmp_path / "mlp.npz")
    assert [p.name for p in tmp_path.iterdir()] == ["mlp.npz"]  # no temporary left behind
    for loaded in (MLPMonitor.load(path), load_monitor(path), Monitor.load(path)):
        assert isinstance(loaded, MLPMonitor)
        assert np.array_equal(loaded.predict_proba(X), mon.predict_proba(X))
        assert loaded.get_params() == mon.get_params()
        assert loaded.history_["loss"] == mon.history_["loss"]
    with np.load(path, allow_pickle=False) as z:
        assert str(z["kind"]) == "mlp" and str(z["layout"]) == "48"


# --- SVM ---------------------------------------------------------------------------------------------------------
def test_svm_numpy_decision_matches_sklearn_and_survives_reload(tmp_path):
    X, y = _svm_toy()
    mon = SVMMonitor().fit(X, y)
    Xt, _ = _svm_toy(n=500, seed=5)
    xs = (Xt - mon.scaler_mean_) / mon.scaler_scale_
    np.testing.assert_allclose(mon.decision_function(Xt), mon.svc_.decision_function(xs), atol=1e-10)
    assert np.array_equal(mon.predict(Xt), mon.svc_.predict(xs) == 1)
    np.testing.assert_allclose(mon.predict_proba(Xt), mon.calibrated_.predict_proba(xs)[:, 1], atol=1e-10)
    # the default threshold reproduces the SVC's own decision on the probabilities
    assert np.array_equal(mon.predict_proba(Xt) >= mon.threshold, mon.predict(Xt))
    loaded = load_monitor(mon.save(tmp_path / "svm.npz"))
    assert isinstance(loaded, SVMMonitor) and loaded.svc_ is None
    assert np.array_equal(loaded.predict(Xt), mon.svc_.predict(xs) == 1)
    np.testing.assert_allclose(loaded.predict_proba(Xt), mon.calibrated_.predict_proba(xs)[:, 1], atol=1e-10)
    assert np.array_equal(loaded.predict_proba(Xt), mon.predict_proba(Xt))
    assert loaded.threshold == mon.threshold
    assert np.array_equal(loaded.predict(Xt, threshold=0.7), mon.predict_proba(Xt) >= 0.7)


def test_svm_needs_both_classes():
    X, _ = _svm_toy(n=40)
    with pytest.raises(VprfuseError, match="each class"):
        SVMMonitor().fit(X, np.ones(40, dtype=int))


# --- thresholds ----------------------------------------------------------------------------------------------------
def test_naive_threshold_calibration_hand_case():
    d = np.array([3.0, 1.0, 5.0, 2.0, 4.0])  # unsorted on purpose
    y = np.array([0, 1, 0, 1, 1])
    mlp = np.array([1, 0, 1, 1, 1], dtype=bool)
    cal = calibrate_naive_thresholds(d, y, mlp, n_points=5)
    assert np.array_equal(cal.thresholds, [1.0, 2.0, 3.0, 4.0, 5.0])
    # target = MLP alone: accepts d in {3,5,2,4}: TP 2 (2,4), FP 2 -> P 1/2; FN = all rejected (1) -> R 2/3
    assert cal.target_precision == 0.5 and cal.target_query_recall == pytest.approx(2 / 3)
    # distance-only, tau = 1..5: TP 1,2,2,3,3; accepted 1..5; rejected 4..0
    np.testing.assert_allclose(cal.precision, [1, 1, 2 / 3, 3 / 4, 3 / 5])
    np.testing.assert_allclose(cal.query_recall, [1 / 5, 2 / 5, 2 / 4, 3 / 4, 3 / 3])
    assert cal.n_p == 5.0 and cal.precision_at_n_p == pytest.approx(0.6)  # |0.6-0.5| is the smallest
    assert cal.n_r == 4.0 and cal.query_recall_at_n_r == pytest.approx(0.75)  # |0.75-0.667| < |0.5-0.667|
    np.testing.assert_allclose(cal.closed_precision, [np.nan, 1, 1 / 2, 2 / 3, 2 / 4], equal_nan=True)


def test_naive_threshold_ties_go_to_the_largest_index_and_undefined_targets_are_nan():
    d = np.array([1.0, 2.0, 3.0, 4.0])
    y = np.array([1, 1, 0, 0])
    cal = calibrate_naive_thresholds(d, y, [True, True, False, False], n_points=4)
    # MLP precision 1: distance-only precision is 1 at tau = 1 and 2 -> the larger, 2
    assert cal.target_precision == 1.0 and cal.n_p == 2.0 and cal.n_p_index == 1
    none = calibrate_naive_thresholds(d, y, np.zeros(4, dtype=bool), n_points=4)
    assert np.isnan(none.n_p) and none.n_p_index == -1 and none.target_query_recall == 0.0
    mon = ThresholdMonitor.from_calibration(none, "n_p")
    assert not mon.predict(d[:, None]).any() and np.all(mon.predict_proba(d[:, None]) == 0)


def test_threshold_monitor_strict_and_probabilities():
    X = np.array([[0.2], [0.5], [0.8]])
    loose, strict = ThresholdMonitor(0.5), ThresholdMonitor(0.5, strict=True)
    assert loose.predict(X).tolist() == [True, True, False]
    assert strict.predict(X).tolist() == [True, False, False]
    p = loose.predict_proba(X)
    assert p[1] == 0.5 and p[0] > 0.5 > p[2] and np.all(np.diff(p) < 0)
    assert np.array_equal(loose.predict(X, threshold=0.5), loose.predict(X))
    assert loose.effective_width == pytest.approx(0.025)


def test_threshold_monitor_fit_maximises_accuracy():
    d = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    y = np.array([1, 1, 1, 0, 1, 0])
    mon = ThresholdMonitor().fit(d[:, None], y)
    # accept <= 0.3 and accept <= 0.5 both make one mistake: the larger wins, placed midway to 0.6
    assert mon.threshold_distance == pytest.approx(0.55)
    assert np.mean(mon.predict(d[:, None]) == y) == pytest.approx(5 / 6)
    assert mon.width_ == pytest.approx(0.05 * (np.percentile(d, 95) - np.percentile(d, 5)))


# --- interface, validation and files --------------------------------------------------------------------------------
def _fitted(kind: str) -> tuple[Monitor, np.ndarray]:
    if kind == "mlp":
        X, y = _toy(n=40)
        return _quick_mlp(epochs=2).fit(X, y), X
    if kind == "svm":
        X, y = _svm_toy(n=60)
        return SVMMonitor().fit(X, y), X
    d = np.linspace(0.0, 1.0, 20)[:, None]
    return ThresholdMonitor().fit(d, (d[:, 0] < 0.4).astype(int)), d


@pytest.mark.parametrize("kind,cls", [("mlp", MLPMonitor), ("svm", SVMMonitor), ("threshold", ThresholdMonitor)])
def test_load_monitor_returns_each_kind(tmp_path, kind, cls):
    mon, X = _fitted(kind)
    assert mon.kind == kind and mon.n_features == LAYOUTS[mon.layout]
    loaded = load_monitor(mon.save(tmp_path / f"{kind}.npz"))
    assert type(loaded) is cls and loaded.layout == mon.layout
    assert np.array_equal(loaded.predict_proba(X), mon.predict_proba(X))
    assert np.array_equal(loaded.predict(X), mon.predict(X))
    other = SVMMonitor if cls is not SVMMonitor else MLPMonitor
    with pytest.raises(VprfuseError, match=f"field 'kind' is '{kind}'"):
        other.load(tmp_path / f"{kind}.npz")


def test_layout_mismatch_and_bad_rows_give_clear_errors():
    mon = MLPMonitor(layout="192", epochs=1, progress=False)
    X = np.zeros((5, 48))
    with pytest.raises(VprfuseError, match=r"expects layout '192' \(192 features\), got 48 columns"):
        mon.fit(X, np.zeros(5))
    fitted, X = _fitted("mlp")
    with pytest.raises(VprfuseError, match=r"expects layout '48' \(48 features\), got 192 columns"):
        fitted.predict_proba(np.zeros((3, 192)))
    bad = X.copy()
    bad[7, 2] = np.nan
    bad[9, 0] = np.inf
    with pytest.raises(VprfuseError, match="row 7"):
        fitted.predict(bad)
    with pytest.raises(ValueError, match="not fitted"):  # a programming error, not a user's
        SVMMonitor().predict(np.zeros((2, 2)))
    with pytest.raises(VprfuseError, match="layout"):
        MLPMonitor(layout="64")


@pytest.mark.parametrize(
    "labels,match",
    [
        (np.array([0, 1, 2, 0, 1, 0]), "got 2 at row 2"),
        (np.array([0, 1, 0.5, 0, 1, 0]), "got 0.5 at row 2"),
        (np.array([0, 1, 0]), "expected 6 labels"),
        (np.zeros((6, 1)), "1-D"),
        (np.array(["a"] * 6), "0 or 1"),
    ],
)
def test_bad_labels_are_refused(labels, match):
    X = np.linspace(0, 1, 6)[:, None]
    for mon in (ThresholdMonitor(), MLPMonitor(layout="distance", epochs=1, progress=False)):
        with pytest.raises(VprfuseError, match=match):
            mon.fit(X, labels)
    with pytest.raises(VprfuseError, match="reference_accept"):
        calibrate_naive_thresholds(X[:, 0], np.zeros(6), labels)


def test_files_that_are_not_monitors_are_refused(tmp_path):
    mon, _ = _fitted("threshold")
    good = mon.save(tmp_path / "t.npz")
    text = tmp_path / "text.npz"
    text.write_text("not a monitor\n")
    npy = tmp_path / "arr.npy"
    np.save(npy, np.zeros(3))
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    truncated = tmp_path / "cut.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    for path, match in [
        (text, "not a vprfuse monitor"),
        (npy, "not a vprfuse monitor"),
        (other, "'metadata' missing"),
        (truncated, "truncated or corrupt|not a vprfuse monitor"),
        (tmp_path / "missing.npz", "not found"),
    ]:
        with pytest.raises(VprfuseError, match=match):
            load_monitor(path)
    with pytest.raises(VprfuseError, match="does not exist"):
        mon.save(tmp_path / "no_such_dir" / "t.npz")


def test_naive_thresholds_build_monitors():
    rng = np.random.default_rng(0)
    d = rng.uniform(size=200)
    y = (d + 0.2 * rng.normal(size=200) < 0.5).astype(int)
    cal = calibrate_naive_thresholds(d, y, d < 0.3)
    assert isinstance(cal, NaiveThresholds) and cal.thresholds.shape == (2000,)
    mons = cal.monitors(strict=True)
    assert mons["n_p"].threshold_distance == cal.n_p and mons["n_r"].threshold_distance == cal.n_r
    assert mons["n_p"].strict and np.array_equal(mons["n_p"].predict(d[:, None]), d < cal.n_p)
    # an MLP stand-in at d < 0.3 is matched by thresholds near 0.3
    assert abs(cal.n_p - 0.3) < 0.1 and abs(cal.n_r - 0.3) < 0.1


def test_a_monitor_with_non_finite_weights_is_damaged(tmp_path):
    mon, _ = _fitted("mlp")
    good = mon.save(tmp_path / "m.npz")
    arrays = dict(np.load(good))
    name = next(k for k in arrays if arrays[k].dtype.kind == "f" and arrays[k].size > 1)
    for bad in (np.nan, np.inf):
        arrays[name] = arrays[name].copy()
        arrays[name].flat[0] = bad
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(MonitorFileError, match="bad.npz: field .* has NaN or infinite values"):
            load_monitor(tmp_path / "bad.npz")


def test_each_monitor_owns_its_acceptance_rule():
    from vprfuse.fusion.core.observe import accept

    d = np.array([0.5, 1.0, 1.5])
    feats = {"distance": d[:, None]}
    thr = ThresholdMonitor(threshold_distance=1.0)
    assert thr.accept(feats, d, "strict").tolist() == [True, False, False]  # the authors' Experiment 1
    assert thr.accept(feats, d, "inclusive").tolist() == [True, True, False]  # their Experiment 2
    assert thr.accept(feats, d).tolist() == [True, True, False]  # its own rule ...
    assert ThresholdMonitor(threshold_distance=1.0, strict=True).accept(feats, d).tolist() == [True, False, False]
    # a learned monitor decides by predict whatever the comparison (an SVM by its decision function)
    svm, X = _fitted("svm")
    d_svm = np.zeros(X.shape[0])  # distances it must not read
    own = svm.predict(X)
    assert 0 < own.sum() < own.size
    for comparison in ("strict", "inclusive", "monitor"):
        assert np.array_equal(svm.accept({"svm": X}, d_svm, comparison), own)
        assert np.array_equal(accept(svm, {"svm": X}, d_svm, comparison), own)  # the core only delegates
    assert accept(thr, feats, d, "strict").tolist() == [True, False, False]
    with pytest.raises(VprfuseError, match="layout 'svm' were not computed"):
        svm.accept(feats, d)
