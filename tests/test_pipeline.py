"""End to end on synthetic worlds: a trained MLP monitor gating VPR factors beats ungated fusion.

The whole chain is real: rendered images, HOG descriptors, chunked matching, the 192 features, a torch MLP trained
with the paper's weighted loss, and GTSAM smoothing.
"""

from __future__ import annotations

import pytest

from vprfuse.datasets.synthetic import make_pair
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.evaluation.compare import compare
from vprfuse.integrity.mlp import MLPMonitor
from vprfuse.integrity.training import train_monitor


@pytest.fixture(scope="module")
def monitor() -> MLPMonitor:
    train = [make_pair("office-train", c, seed=1, length_m=40.0, descriptor="hog") for c in ("normal", "adverse")]
    pairs = [(p.reference, p.query, p.tolerance_m) for p in train]
    # the paper's MLP on 192 features, with a larger learning rate for these short routes
    mon, _ = train_monitor(pairs, preset="paper", alpha=10.0, epochs=15, mlp_params={"lr": 1e-4}, progress=False)
    return mon


@pytest.mark.parametrize("seed", [2, 3])
def test_gated_fusion_beats_ungated_on_an_unseen_adverse_world(monitor, seed):
    test = make_pair("office", "adverse", seed=seed, length_m=40.0, descriptor="hog")
    obs = observe(test.reference, test.query, {"monitor": monitor}, test.tolerance_m)
    labels, accepted = obs.verdicts["oracle"], obs.verdicts["monitor"]
    # the monitor verifies: what it accepts is far more often in tolerance than VPR's raw output
    assert accepted.sum() > 20
    assert labels[accepted].mean() > labels.mean() + 0.3
    table = compare(obs, ("ungated", "gated", "gated+cauchy", "oracle"), progress=False).table()
    ungated, gated, robust = table["ungated"], table["gated"], table["gated+cauchy"]
    assert gated["along_track_mean_m"] < ungated["along_track_mean_m"]
    assert robust["along_track_mean_m"] < 0.2 * ungated["along_track_mean_m"]
    assert robust["along_track_max_m"] < 0.2 * ungated["along_track_max_m"]
    assert robust["along_track_mean_m"] < 5 * table["oracle"]["along_track_mean_m"] + 0.1


def test_observes_bad_arguments_are_config_errors_before_matching_and_compare_takes_one_name() -> None:
    from vprfuse.errors import ConfigError

    pair = make_pair("campus", "adverse", seed=2, descriptor="hog", length_m=30)
    ref, qry, tol = pair.reference, pair.query, pair.tolerance_m
    for kw, needle in [
        ({"tolerance_m": "1"}, "tolerance_m"),
        ({"tolerance_m": 0.0}, "tolerance_m"),
        ({"candidates": -1}, "candidates"),
        ({"candidates": 2.5}, "candidates"),
        ({"workers": 0}, "workers"),
        ({"primary": "mlp"}, "primary"),
    ]:
        with pytest.raises(ConfigError, match=needle):
            observe(ref, qry, {}, **{"tolerance_m": tol, **kw})
    obs = observe(ref, qry, None, tol)  # None: no monitors
    assert set(obs.verdicts) == {"vpr", "oracle"} and obs.probability is None
    assert list(compare(obs, "ungated", progress=False).results) == ["ungated"]
