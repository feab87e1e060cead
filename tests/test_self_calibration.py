"""Self-calibration: the rule itself, and the default monitor on a world of a look it was never trained on."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from vprfuse.datasets.synthetic import make_pair
from vprfuse.errors import ConfigError
from vprfuse.fusion.evaluation.compare import compare_pair
from vprfuse.integrity.gate_report import empty_gate_line, gate_summary
from vprfuse.integrity.monitor import load_monitor
from vprfuse.integrity.self_calibration import (
    DEFAULT_MIN_FRAMES,
    fit_mixture,
    log_threshold,
    sequence_thresholds,
    whole_log_threshold,
)
from vprfuse.integrity.training import label_pair, train_monitor

MODES = ("smooth", "causal")
TOL = 0.5


def _scores(rng: np.random.Generator, n_good: int, n_bad: int) -> np.ndarray:
    z = np.concatenate([rng.normal(2.5, 0.6, n_good), rng.normal(-2.0, 1.0, n_bad)])
    return 1.0 / (1.0 + np.exp(-rng.permutation(z)))


def test_mixture_finds_both_modes():
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.normal(-2.0, 1.0, 700), rng.normal(3.0, 0.5, 300)])
    mix = fit_mixture(z)
    assert mix.means == pytest.approx([-2.0, 3.0], abs=0.15)
    assert mix.sds == pytest.approx([1.0, 0.5], abs=0.1)
    assert mix.weights == pytest.approx([0.7, 0.3], abs=0.03)
    assert mix.upper_posterior(np.array([3.0]))[0] > 0.99 > mix.upper_posterior(np.array([-2.0]))[0]


def test_threshold_moves_only_down_and_not_below_the_floor():
    rng = np.random.default_rng(1)
    p = _scores(rng, 300, 700)
    # a trained threshold above every score of this log: self-calibration lowers it into the upper mode
    th = whole_log_threshold(p, 0.9999)
    assert 0.5 <= th < p.max()
    kept = np.mean(p >= th)
    assert 0.05 < kept <= 0.3
    # a low trained threshold is never raised, and never lowered below the paper's 0.5
    assert whole_log_threshold(p, 0.6) <= 0.6
    assert whole_log_threshold(p, 0.6) >= 0.5
    assert whole_log_threshold(p, 0.3) == 0.3
    # a log of one mode gives no fit of its own: the trained threshold stands
    one = 1.0 / (1.0 + np.exp(-rng.normal(0.0, 1.0, 1000)))
    assert log_threshold(np.full(50, 0.7)) is None
    assert whole_log_threshold(np.full(50, 0.7), 0.95) == 0.95
    assert whole_log_threshold(one, 0.95) <= 0.95


def test_running_fit_reads_only_the_past():
    rng = np.random.default_rng(2)
    p = _scores(rng, 500, 1500)
    th = sequence_thresholds(p, 0.9999)
    later = p.copy()
    later[1200:] = rng.uniform(0, 1, later.size - 1200)  # another future
    th2 = sequence_thresholds(later, 0.9999)
    assert np.array_equal(th[:1200], th2[:1200])
    assert np.all(th[:DEFAULT_MIN_FRAMES] == 0.9999)  # nothing is fitted before min_frames
    assert th[-1] < 0.9999  # ... and once the log's modes have settled, it is
    with pytest.raises(ConfigError):
        sequence_thresholds(p, 0.9, posterior=1.0)


def test_gate_line_names_threshold_share_and_scores():
    p = np.linspace(0.1, 0.8, 200)
    s = gate_summary(p, p >= 0.9, 0.9)
    line = empty_gate_line("monitor", s)
    assert "accepted 0 of 200 matches (0.0%) at threshold 0.900" in line
    assert "max 0.800" in line and "every score lies below it" in line
    assert empty_gate_line("monitor", gate_summary(p, p >= 0.5, 0.5)) is None
    # rescued by self-calibration: still said, with both thresholds
    s = gate_summary(p, p >= 0.7, 0.9, log_thresholds=np.full(200, 0.7), accepted_trained=p >= 0.9)
    line = empty_gate_line("monitor", s)
    assert "trained threshold 0.900 would accept 0 of 200" in line and "self-calibrated to threshold 0.700" in line


# --- the default monitor on a look it never saw --------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained():
    train = make_pair("office-train", "normal", seed=0, descriptor="hog")
    pairs = [(train.reference, train.query, TOL)]
    auto, _ = train_monitor(pairs, progress=False)
    paper, _ = train_monitor(pairs, preset="paper", progress=False)
    return auto, paper


def _precision_recall(monitor, pair, causal=False):
    lm = label_pair(pair.reference, pair.query, TOL, (monitor.layout,))
    acc = monitor.accept_log(lm.matches.features[monitor.layout], causal=causal)
    y = lm.labels.astype(bool)
    return float((acc & y).sum() / max(acc.sum(), 1)), float((acc & y).sum() / y.sum())


@pytest.mark.slow
@pytest.mark.parametrize(("condition", "seed"), [("normal", 1), ("adverse", 2), ("adverse", 3)])
def test_default_monitor_transfers_to_an_unseen_look(trained, condition, seed, tmp_path):
    auto, paper = trained
    assert auto.self_calibrate and not paper.self_calibrate
    auto.save(tmp_path / "m.npz")
    assert load_monitor(tmp_path / "m.npz").self_calibrate  # the rule travels with the file
    pair = make_pair("warehouse", condition, seed=seed, descriptor="hog")
    p, r = _precision_recall(auto, pair)
    pp, rp = _precision_recall(paper, pair)
    assert p >= 0.9 and r >= 0.3, (p, r)
    assert p >= pp  # no less precise than the paper's recipe, which accepts at 0.5
    pc, rc = _precision_recall(auto, pair, causal=True)
    assert pc >= 0.9 and rc >= 0.3, (pc, rc)
    policies = ("gated", "soft", "gated+cauchy", "oracle")
    comps = compare_pair(pair.reference, pair.query, {"monitor": auto}, TOL, policies=policies, modes=MODES)
    for mode, comp in comps.items():
        oracle = comp.results["oracle"].metrics["along_track_mean_m"]
        for policy in ("gated", "soft", "gated+cauchy"):
            m = comp.results[policy].metrics
            assert m["localized_fraction"] >= 0.9, (mode, policy, m)
            assert m["along_track_mean_m"] <= 1.5 * oracle + 0.2, (mode, policy, m, oracle)
    comp = comps["smooth"]
    gates = comp.obs.metadata["gates"]["monitor"]
    assert gates["accepted_share"] == pytest.approx(comp.results["gated"].metrics["gate_accepted_share"])


@pytest.mark.slow
def test_compare_says_when_a_strict_monitor_accepts_almost_nothing(tmp_path):
    train = make_pair("office-train", "adverse", seed=5, descriptor="hog")
    other = make_pair("warehouse", "adverse", seed=1, descriptor="hog")
    paths = {}
    for name, tr in (("tr_ref", train.reference), ("tr_qry", train.query), ("ref", other.reference)):
        paths[name] = str(tr.save(tmp_path / f"{name}.npz"))
    paths["qry"] = str(other.query.save(tmp_path / "qry.npz"))
    cli = [sys.executable, "-m", "vprfuse.app.cli"]
    mon = str(tmp_path / "strict.npz")
    args = ["train", "--pair", paths["tr_ref"], paths["tr_qry"], "--tolerance", str(TOL), "--out", mon]
    done = subprocess.run([*cli, *args, "--target-precision", "0.999"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    args = ["compare", "--reference", paths["ref"], "--query", paths["qry"], "--monitor", mon]
    args += ["--tolerance", str(TOL), "--policies", "gated,oracle", "--out", str(tmp_path / "out")]
    done = subprocess.run([*cli, *args], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if "monitor 'monitor'" in ln]
    assert len(lines) == 1, done.stderr
    strict = load_monitor(mon)
    assert f"threshold {strict.threshold:.3f}" in lines[0]
    assert re.search(r"accept(s|ed)? \d+ of \d+ matches \(\d+\.\d%\)", lines[0]), lines[0]
