"""A matched log wherever a reference/query pair goes: the score-only features, observations, the monitor, and
``train``/``compare``/``smooth --matches`` on a small log written by the test (a robot driving three laps of a
circle, localizing against its own earlier laps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vprfuse.app.cli import main
from vprfuse.datasets.matched_log import read_matched_log, write_matched_log
from vprfuse.errors import ConfigError, MonitorFileError
from vprfuse.fusion.core.observe import log_candidates, observe_log
from vprfuse.fusion.evaluation.compare import run_policy
from vprfuse.integrity.log_features import LOG_LAYOUTS, candidate_support, log_features, log_labels
from vprfuse.integrity.log_training import train_log_monitor

RADIUS_M, SPEED_MPS, LAPS = 8.0, 1.0, 3


def _pose(t: np.ndarray) -> np.ndarray:
    a = t * SPEED_MPS / RADIUS_M
    return np.column_stack([RADIUS_M * np.sin(a), RADIUS_M * (1.0 - np.cos(a)), a])


def _write_loop_log(tmp: Path, seed: int = 0) -> Path:
    """Keyframes every second from the second lap on; each has its true place a lap earlier (found 60 % of the
    time) and two or three wrong earlier places; wrong candidates often score best."""
    rng = np.random.default_rng(seed)
    lap = 2 * np.pi * RADIUS_M / SPEED_MPS
    t_end = LAPS * lap
    gt_t = np.round(np.arange(0.0, t_end, 0.1), 6)
    q, r, s = [], [], []
    for t1 in np.arange(lap + 1.0, t_end - 1.0, 1.0):
        cands = []
        if rng.random() < 0.6:
            cands.append((np.round(t1 - lap, 1), rng.uniform(0.5, 1.0)))
        for _ in range(rng.integers(2, 4)):
            t2 = np.round(rng.uniform(0.0, t1 - 15.0), 1)
            cands.append((t2, rng.uniform(0.3, 0.9)))
        seen = set()
        for t2, score in cands:
            if t2 in seen:
                continue
            seen.add(t2)
            q.append(t1)
            r.append(t2)
            s.append(score)
    st = np.round(np.arange(0.0, t_end, 0.1), 6)
    velocities = {
        "stamp_s": st,
        "vx_mps": SPEED_MPS * (1.0 + 0.01 * rng.standard_normal(st.size)),
        "vy_mps": np.zeros(st.size),
        "wz_radps": SPEED_MPS / RADIUS_M + 0.002 * rng.standard_normal(st.size),
        "var_vx": np.full(st.size, 1e-3),
        "var_vy": np.full(st.size, 1e-3),
        "var_wz": np.full(st.size, 1e-4),
    }
    return write_matched_log(
        tmp / "loop_log",
        reference=(gt_t, _pose(gt_t)),
        matches={"query_stamp_s": np.array(q), "reference_stamp_s": np.array(r), "score": np.array(s)},
        velocities=velocities,
        ground_truth=(gt_t, _pose(gt_t)),
        noise="rate",
        tolerance_m=1.0,
    )


@pytest.fixture(scope="module")
def loop_log(tmp_path_factory) -> Path:
    return _write_loop_log(tmp_path_factory.mktemp("loop"))


def test_support_tells_right_fixes_from_wrong_ones(loop_log: Path) -> None:
    log = read_matched_log(loop_log)
    y = log_labels(log)
    assert 0.2 < y.mean() < 0.8
    feats = log_features(log, list(LOG_LAYOUTS))
    assert {k: v.shape for k, v in feats.items()} == {"scores": (len(log), 5), "scores+odo": (len(log), 17)}
    sup = candidate_support(log).min(axis=1)
    # a right best candidate is predicted by some earlier candidate and odometry; a wrong one (random place) not
    assert np.median(sup[y == 1]) < 0.5 < np.median(sup[y == 0])
    # causal: the features of the first frames do not change when later frames are dropped
    head = log.window(-np.inf, log.times_s[40])
    np.testing.assert_allclose(log_features(head, ["scores+odo"])["scores+odo"], feats["scores+odo"][:40])


def test_candidates_end_with_a_neutral_background_column(loop_log: Path) -> None:
    log = read_matched_log(loop_log)
    cand = log_candidates(log)
    counts = np.diff(log.frame_start)
    assert cand.index.shape == (len(log), counts.max() + 1)
    np.testing.assert_array_equal(cand.index[:, 0], log.match_ref[log.best])
    np.testing.assert_allclose(cand.distance[:, 0], -log.goodness[log.best], rtol=1e-6)
    # sorted by distance, the last column (and every pad) at the background level
    assert np.all(np.diff(cand.distance, axis=1) >= 0)
    np.testing.assert_allclose(cand.distance[:, -1], cand.row_median)
    assert np.all(cand.row_median > cand.distance[np.arange(len(log)), counts - 1])


def test_observations_of_a_log_run_every_kind_of_policy(loop_log: Path) -> None:
    log = read_matched_log(loop_log)
    monitor, report = train_log_monitor([log], epochs=(40,), target_precision=0.8)
    assert monitor.layout in LOG_LAYOUTS and monitor.training_context["descriptor"] == "matched-log scores"
    obs = observe_log(log, {"monitor": monitor})
    assert obs.odom_covariance is not None and obs.candidates is not None
    np.testing.assert_array_equal(obs.verdicts["oracle"], log_labels(log).astype(bool))
    for policy, mode in (("oracle", "smooth"), ("robust:cauchy", "causal"), ("topo", "smooth"), ("gated", "smooth")):
        res = run_policy(obs, policy, mode=mode)
        assert res.not_scored is None, (policy, res.not_scored)
    # the oracle gate on a loop log is accurate to the odometry between fixes
    assert run_policy(obs, "oracle", mode="smooth").metrics["ape_rmse_m"] < 0.5
    # a log's odometry noise read per sample is far more confident than read as a rate
    per = read_matched_log(loop_log, noise="per_sample")
    assert per.odom_covariance[-1, 0, 0] < 0.2 * log.odom_covariance[-1, 0, 0]


def test_descriptor_monitors_and_unknown_layouts_are_refused(loop_log: Path) -> None:
    log = read_matched_log(loop_log)
    with pytest.raises(ConfigError, match="layout '192' needs descriptors"):
        train_log_monitor([log], layout="192")
    monitor, _ = train_log_monitor([log], epochs=(5,), layout="scores")
    monitor.layout = "48"  # what a descriptor monitor reads
    with pytest.raises(MonitorFileError, match="reads layout '48'.*train one on matched logs"):
        observe_log(log, {"monitor": monitor})


def test_cli_train_compare_and_smooth_take_a_matched_log(loop_log: Path, tmp_path: Path, capsys) -> None:
    mon = tmp_path / "mon.npz"
    rc = main(["train", "--matches", str(loop_log), "--epochs", "40", "--target-precision", "0.8", "--out", str(mon)])
    assert rc == 0 and mon.exists()
    out = tmp_path / "cmp"
    policies = "ungated,gated,robust:cauchy,topo,oracle"
    rc = main(["compare", "--matches", str(loop_log), "--monitor", str(mon), "--policies", policies, "--out", str(out)])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == set(policies.split(","))
    assert metrics["oracle"]["ape_rmse_m"] < metrics["ungated"]["ape_rmse_m"]
    assert (out / "trajectories").is_dir()
    rc = main(
        ["smooth", "--matches", str(loop_log), "--policy", "topo:vpr", "--mode", "causal", "--window", "60:", "--out",
         str(tmp_path / "sm")]
    )  # fmt: skip
    assert rc == 0 and (tmp_path / "sm" / "trajectory.tum").exists()
    capsys.readouterr()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--reference", "r.npz"], "not both"),
        (["--window", "9:3"], "--window: expected START < END"),
        (["--baseline", "svm=s.npz"], "--baseline: the svm/np/nr baselines need descriptor distances"),
    ],
)
def test_cli_log_flags_are_checked_first(loop_log: Path, tmp_path: Path, capsys, args, message) -> None:
    rc = main(["compare", "--matches", str(loop_log), *args, "--policies", "oracle", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and err.startswith("vprfuse: error:") and message in err
    assert not (tmp_path / "o").exists()


def test_cli_a_damaged_log_is_one_line_naming_file_row_and_field(tmp_path: Path, capsys) -> None:
    folder = _write_loop_log(tmp_path)
    lines = (folder / "matches.csv").read_text().splitlines()
    lines[5] = lines[5].split(",")[0] + ",nan," + lines[5].split(",")[2]
    (folder / "matches.csv").write_text("\n".join(lines) + "\n")
    rc = main(["compare", "--matches", str(folder), "--policies", "oracle", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0
    assert "matches.csv: row 6: field 'reference_stamp_s': expected a finite number" in err
    rc = main(["train", "--matches", str(folder), "--pair", "a", "b", "--out", str(tmp_path / "m.npz")])
    assert rc == 2 and "not both" in capsys.readouterr().err


def test_a_sweep_manifest_takes_a_matched_log(loop_log: Path, tmp_path: Path) -> None:
    from vprfuse.app.manifest import load_manifest
    from vprfuse.app.sweep import prepare_input, run_pair

    mon = tmp_path / "mon.npz"
    monitor, _ = train_log_monitor([read_matched_log(loop_log)], epochs=(20,), layout="scores+odo")
    monitor.save(mon)
    path = tmp_path / "sweep.toml"
    path.write_text(
        f'policies = ["ungated", "oracle"]\nmodes = ["smooth", "causal"]\nmonitor = "{mon}"\n'
        f'[[pairs]]\nname = "loop"\nmatches = "{loop_log}"\n'
    )
    m = load_manifest(path)
    (pair,) = m.pairs
    assert pair.matches and pair.tolerance_m == 1.0 and pair.reference.path == pair.query.path
    prep = prepare_input(pair.reference, str(tmp_path / "cache"))
    out = run_pair(pair, prep, prep, m.policies, m.modes, str(tmp_path / "pairs"), resume=False)
    rows = {(r["policy"], r["mode"]): r for r in out["rows"]}
    assert set(rows) == {(p, md) for p in ("ungated", "oracle") for md in ("smooth", "causal")}
    assert rows[("oracle", "smooth")]["ape_rmse_m"] < rows[("ungated", "smooth")]["ape_rmse_m"]
    assert (tmp_path / "pairs" / "loop" / "smooth" / "metrics.json").exists()
    # a pair cannot be a log and a traverse pair at once, and a folder without matched_log.json is refused
    path.write_text(f'monitor = "{mon}"\n[[pairs]]\nmatches = "{tmp_path}"\nquery = "q.npz"\n')
    with pytest.raises(ConfigError, match="not both"):
        load_manifest(path)
    path.write_text(f'monitor = "{mon}"\n[[pairs]]\nname = "x"\nmatches = "{tmp_path}"\n')
    with pytest.raises(ConfigError, match="not a matched log"):
        load_manifest(path)


def test_a_distance_scored_log_with_reference_rows_gives_the_same_observations(loop_log: Path, tmp_path: Path) -> None:
    log = read_matched_log(loop_log)
    rows = log.match_frame
    other = write_matched_log(
        tmp_path / "dist",
        reference=(log.ref_times_s, log.ref_xyyaw),
        matches={
            "query_stamp_s": log.times_s[rows],
            "reference_id": log.match_ref,
            "score": 1.0 - log.match_score,  # a distance: smaller is better
            "rank": log.match_rank,
        },
        odometry_poses=(log.times_s, log.odom_xyyaw),
        ground_truth=(log.times_s, log.gt_xyyaw),
        score="distance",
        tolerance_m=1.0,
    )
    a, b = observe_log(log, {}), observe_log(read_matched_log(other), {})
    np.testing.assert_array_equal(a.match_index, b.match_index)
    np.testing.assert_array_equal(a.verdicts["oracle"], b.verdicts["oracle"])
    np.testing.assert_array_equal(a.candidates.index[:, 0], b.candidates.index[:, 0])
    assert b.odom_covariance is None and b.metadata["score_direction"] == "distance"
    fa, fb = log_features(log, ["scores+odo"]), log_features(read_matched_log(other), ["scores+odo"])
    # the same candidates in the same order: everything but the score's own level agrees
    np.testing.assert_allclose(fa["scores+odo"][:, 1:3], fb["scores+odo"][:, 1:3], atol=1e-6)
    np.testing.assert_allclose(fa["scores+odo"][:, 4:], fb["scores+odo"][:, 4:], atol=1e-4)  # TUM keeps 6 decimals
