"""The TUC SLAM importer: small files in the dataset's format written by the test, the exclusion rule, the CLI, and
the real Corridor sequence where ../shared/data has it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vprfuse.app.cli import main
from vprfuse.datasets.importers import IMPORTERS, get_importer
from vprfuse.datasets.importers.tuc_slam import import_tuc_slam
from vprfuse.datasets.matched_log import META_NAME, read_matched_log
from vprfuse.errors import ConfigError, DataError

RADIUS_M, SPEED_MPS = 5.0, 0.5


def _circle(t: np.ndarray) -> np.ndarray:
    """Ground truth: 10 s standing at the start, then counter-clockwise round a circle, from (1, 2)."""
    a = np.maximum(t - 10.0, 0.0) * SPEED_MPS / RADIUS_M
    return np.column_stack([1.0 + RADIUS_M * np.sin(a), 2.0 + RADIUS_M * (1.0 - np.cos(a)), a])


def _write_sequence(tmp: Path, loops: list[tuple[float, float, float]], extra_line: str = "") -> tuple[Path, Path]:
    lap = 2 * np.pi * RADIUS_M / SPEED_MPS  # s
    t = np.round(np.arange(0.0, 10.0 + 2 * lap, 0.1), 6)
    moving = t >= 10.0
    lines = [
        f"odom2 {ti:.6f} {SPEED_MPS * m:.6f} 0 {SPEED_MPS / RADIUS_M * m:.9f} 0.0025 0.0025 0.0001"
        for ti, m in zip(t, moving.astype(float), strict=True)
    ]
    lines += [f"loop {a} {b} {s}" for a, b, s in sorted(loops)]
    inp = tmp / "Seq_Input.txt"
    inp.write_text("\n".join(lines) + "\n" + extra_line)
    g_t = np.round(np.arange(0.0, t[-1] + 1e-9, 0.2), 6)
    gt = _circle(g_t)
    gl = [f"point2 {a:.6f} {x:.9f} {y:.9f} 0 0 0 0" for a, (x, y, _) in zip(g_t, gt, strict=True)]
    gl += [f"angle {a:.6f} {w:.9f} 0" for a, w in zip(g_t, gt[:, 2], strict=True)]
    gtp = tmp / "Seq_GT.txt"
    gtp.write_text("\n".join(gl) + "\n")
    return inp, gtp


LAP_S = 2 * np.pi * RADIUS_M / SPEED_MPS
LOOPS = [
    (8.0, 2.05, 1.0),  # standing still (6 s apart): excluded by time
    (21.33, 19.07, 0.9),  # 2.26 s apart: excluded by time
    (25.05, 13.3, 0.8),  # 11.75 s but only 5.9 m... kept
    (24.0, 11.0, 0.7),  # 13 s apart, 6.5 m travelled: kept
    (20.5, 5.0, 0.6),  # 15.5 s apart but only 5.25 m travelled (standing until 10 s): kept
    (18.0, 3.0, 0.6),  # 15 s apart, 4 m travelled (standing until 10 s): excluded by travel
    (10.0 + LAP_S + 7.37, 10.0 + 7.37, 1.0),  # a lap later at the same place: a correct match
    (10.0 + LAP_S + 7.37, 10.0 + 40.11, 0.5),  # the same keyframe, a wrong place
]


def test_import_casts_matches_as_fixes_at_the_earlier_position(tmp_path: Path) -> None:
    inp, gtp = _write_sequence(tmp_path, LOOPS)
    out = import_tuc_slam(inp, gtp, tmp_path / "log")
    meta = json.loads((out / META_NAME).read_text())
    ex = meta["exclusion"]
    assert (ex["excluded_by_time"], ex["excluded_by_travel"], ex["kept"]) == (2, 1, 5)
    log = read_matched_log(out)
    assert len(log) == 4 and log.score_direction == "similarity" and log.odom_covariance is not None
    # the fix of each candidate is the ground-truth position at t2, which lies on neither grid
    t2 = log.ref_times_s[log.match_ref]
    np.testing.assert_allclose(log.ref_xyyaw[log.match_ref, :2], _circle(t2)[:, :2], atol=2e-3)
    # the correct match of the second lap is within 1 cm of the truth, the wrong one far away
    last = log.match_frame == len(log) - 1
    err = np.hypot(*(log.ref_xyyaw[log.match_ref[last], :2] - log.gt_xyyaw[-1, :2]).T)
    assert err.min() < 0.01 and err.max() > 5.0
    # dead reckoning of the velocities follows the circle (the odometry frame starts at the origin)
    np.testing.assert_allclose(log.odom_xyyaw[:, 2], _circle(log.times_s)[:, 2], atol=1e-3)
    # the rate reading: var_vx * seconds of log
    np.testing.assert_allclose(log.odom_covariance[:, 2, 2], 1e-4 * log.times_s, rtol=0.02)


def test_exclusion_is_settable_and_bad_settings_or_files_are_one_line(tmp_path: Path) -> None:
    inp, gtp = _write_sequence(tmp_path, LOOPS)
    out = import_tuc_slam(inp, gtp, tmp_path / "log0", min_gap_s=0.0, min_travel_m=0.0)
    assert json.loads((out / META_NAME).read_text())["exclusion"]["kept"] == 8
    with pytest.raises(ConfigError, match="min_gap_s"):
        import_tuc_slam(inp, gtp, tmp_path / "x", min_gap_s=-1.0)
    with pytest.raises(ConfigError, match="noise"):
        import_tuc_slam(inp, gtp, tmp_path / "x", noise="white")
    bad, _ = _write_sequence(tmp_path, LOOPS, extra_line="loop 30.0 nan 0.5\n")
    with pytest.raises(DataError, match=r"Seq_Input\.txt: row \d+: a loop line holds NaN"):
        import_tuc_slam(bad, gtp, tmp_path / "x")
    bad, _ = _write_sequence(tmp_path, LOOPS, extra_line="lop 30.0 1.0 0.5\n")
    with pytest.raises(DataError, match=r"row \d+: field 'type'"):
        import_tuc_slam(bad, gtp, tmp_path / "x")
    bad, _ = _write_sequence(tmp_path, [*LOOPS, (30.0, 40.0, 0.5)])
    with pytest.raises(DataError, match=r"field 't2': must be earlier"):
        import_tuc_slam(bad, gtp, tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_cli_import_registration(tmp_path: Path, capsys) -> None:
    assert "tuc-slam" in IMPORTERS and get_importer("tuc-slam").inputs == ("INPUT", "GT")
    inp, gtp = _write_sequence(tmp_path, LOOPS)
    assert main(["import", "tuc-slam", str(inp), str(gtp), "--out", str(tmp_path / "cli"), "--min-gap-s", "1"]) == 0
    assert json.loads((tmp_path / "cli" / META_NAME).read_text())["exclusion"]["min_gap_s"] == 1.0
    assert "4 query frames" in capsys.readouterr().out
    # an existing output is refused without --force, replaced with it
    assert main(["import", "tuc-slam", str(inp), str(gtp), "--out", str(tmp_path / "cli")]) == 2
    assert main(["import", "tuc-slam", str(inp), str(gtp), "--out", str(tmp_path / "cli"), "--force"]) == 0
    assert main(["import", "tuc-slam", str(inp), str(tmp_path / "none.txt"), "--out", str(tmp_path / "n")]) == 2
    assert "none.txt: no such file" in capsys.readouterr().err


def test_corridor_imports_with_the_published_facts(shared_data: Path, tmp_path: Path) -> None:
    root = shared_data / "tuc-slam"
    if not (root / "Corridor_Input.txt").exists():
        pytest.skip(f"TUC SLAM Corridor not found under {root}")
    out = import_tuc_slam(root / "Corridor_Input.txt", root / "Corridor_GT.txt", tmp_path / "corridor")
    ex = json.loads((out / META_NAME).read_text())["exclusion"]
    assert ex["matches_read"] == 10019 and ex["kept"] > 9000
    log = read_matched_log(out)
    err = np.hypot(*(log.ref_xyyaw[log.match_ref, :2] - log.gt_xyyaw[log.match_frame, :2]).T)
    assert 0.15 < float(np.mean(err < 1.0)) < 0.3  # "only 22 % of the matches lie within 1 m"
    # the odometry turns about -7.4 rad where the robot turned about -3.2 rad
    assert log.odom_xyyaw[-1, 2] - log.odom_xyyaw[0, 2] == pytest.approx(-7.45, abs=0.2)


@pytest.mark.slow
def test_corridor_end_to_end_import_train_compare_every_policy_both_modes(
    shared_data: Path, tmp_path: Path, capsys
) -> None:
    root = shared_data / "tuc-slam"
    if not (root / "Corridor_Input.txt").exists():
        pytest.skip(f"TUC SLAM Corridor not found under {root}")
    from vprfuse.fusion.core.policies import POLICIES

    log = tmp_path / "corridor"
    assert main(["import", "tuc-slam", str(root / "Corridor_Input.txt"), str(root / "Corridor_GT.txt"), "--out",
                 str(log)]) == 0  # fmt: skip
    mon = tmp_path / "mon.npz"
    train = ["train", "--matches", str(log), "--window", "600:1387", "--layout", "scores+odo", "--alpha", "1"]
    assert main([*train, "--epochs", "50", "--target-precision", "0.9", "--out", str(mon)]) == 0
    baselines = ("svm", "np", "nr")  # need descriptor distances
    for mode in ("smooth", "causal"):
        names = [p.name for p in POLICIES.values() if mode in p.modes and p.gate not in baselines]
        out = tmp_path / f"cmp_{mode}"
        rc = main(["compare", "--matches", str(log), "--window", "1387:", "--monitor", str(mon), "--mode", mode,
                   "--policies", ",".join(names), "--out", str(out)])  # fmt: skip
        assert rc == 0
        metrics = json.loads((out / "metrics.json").read_text())
        assert set(metrics) == set(names)
        assert metrics["oracle"]["ape_rmse_m"] < metrics["ungated"]["ape_rmse_m"]
    assert "Traceback" not in capsys.readouterr().err
