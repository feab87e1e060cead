"""Matched logs: the folder format written by the tests themselves, read back, and each kind of damage refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vprfuse.datasets.matched_log import (
    META_NAME,
    integrate_velocities,
    read_matched_log,
    read_tum,
    write_matched_log,
)
from vprfuse.errors import DataError


def _square(n: int = 41, side: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A path along the x axis then up: stamps 0..n-1 s, poses (n, 3)."""
    t = np.arange(n, dtype=np.float64)
    x = np.minimum(t, 20.0) * side / 20.0
    y = np.maximum(t - 20.0, 0.0) * side / 20.0
    yaw = np.where(t < 20, 0.0, np.pi / 2)
    return t, np.column_stack([x, y, yaw])


def _write(tmp: Path, velocities: bool = False, **kw) -> Path:
    ref_t, ref = _square()
    q_t = np.array([2.5, 2.5, 7.25, 11.0, 11.0, 11.0])
    matches = {
        "query_stamp_s": q_t,
        "reference_stamp_s": np.array([2.0, 30.0, 7.0, 11.0, 12.0, 35.0]),
        "score": np.array([0.9, 0.4, 0.8, 0.5, 0.7, 0.6]),
    }
    matches.update(kw.pop("matches", {}))
    if velocities:
        st = np.arange(0.0, 15.01, 0.1)
        odo = {
            "velocities": {
                "stamp_s": st,
                "vx_mps": np.full(st.size, 0.5),
                "vy_mps": np.zeros(st.size),
                "wz_radps": np.zeros(st.size),
                "var_vx": np.full(st.size, 0.0025),
                "var_vy": np.full(st.size, 0.0025),
                "var_wz": np.full(st.size, 1e-4),
            },
            "noise": kw.pop("noise", "rate"),
        }
    else:
        odo = {"odometry_poses": (ref_t, ref - ref[0])}
    return write_matched_log(
        tmp / "log", (ref_t, ref), matches, ground_truth=(ref_t, ref), tolerance_m=1.0, **odo, **kw
    )


def test_round_trip_frames_candidates_and_interpolation(tmp_path: Path) -> None:
    log = read_matched_log(_write(tmp_path))
    np.testing.assert_array_equal(log.times_s, [2.5, 7.25, 11.0])
    np.testing.assert_array_equal(log.match_frame, [0, 0, 1, 2, 2, 2])
    np.testing.assert_array_equal(log.match_ref, [2, 30, 7, 11, 12, 35])
    # ranks by score within each frame, best first
    np.testing.assert_array_equal(log.match_rank, [1, 2, 1, 3, 1, 2])
    np.testing.assert_array_equal(log.best, [0, 2, 4])
    # ground truth and odometry interpolated to the keyframe stamps, which are on neither grid
    np.testing.assert_allclose(log.gt_xyyaw[:, :2], [[1.25, 0.0], [3.625, 0.0], [5.5, 0.0]], atol=1e-6)
    np.testing.assert_allclose(log.odom_xyyaw[:, 0], [1.25, 3.625, 5.5], atol=1e-6)
    assert log.odom_covariance is None and log.score_direction == "similarity" and log.tolerance_m == 1.0
    sub = log.window(5.0, 20.0)
    np.testing.assert_array_equal(sub.match_frame, [0, 1, 1, 1])
    np.testing.assert_array_equal(sub.times_s, [7.25, 11.0])


def test_velocities_integrate_and_the_noise_choice_scales_the_covariance(tmp_path: Path) -> None:
    rate = read_matched_log(_write(tmp_path / "a", velocities=True, noise="rate"))
    per = read_matched_log(_write(tmp_path / "b", velocities=True, noise="per_sample"))
    np.testing.assert_allclose(rate.odom_xyyaw[:, 0], 0.5 * rate.times_s, atol=1e-9)
    # rate: var * t; per sample: var * dt² per whole 0.1 s sample, var * h² for the partial step h to 7.25 s
    np.testing.assert_allclose(rate.odom_covariance[:, 0, 0], 0.0025 * rate.times_s, rtol=1e-6)
    per_expected = 0.0025 * np.array([0.01 * 25, 0.01 * 72 + 0.05**2, 0.01 * 110])
    np.testing.assert_allclose(per.odom_covariance[:, 0, 0], per_expected, rtol=1e-6)
    np.testing.assert_allclose(rate.odom_covariance[:, 2, 2], 1e-4 * rate.times_s, rtol=1e-6)


def test_integrating_a_turn_closes_a_circle() -> None:
    t = np.arange(0.0, 2 * np.pi + 1e-9, 0.01)
    v = np.column_stack([np.ones_like(t), np.zeros_like(t), np.ones_like(t)])  # radius 1 m
    at = np.array([np.pi / 2, 3.0, t[-1]])
    xy, _ = integrate_velocities(t, v, at)
    np.testing.assert_allclose(xy[:, :2], np.column_stack([np.sin(at), 1.0 - np.cos(at)]), atol=1e-5)
    np.testing.assert_allclose(xy[:, 2], at, atol=1e-12)


def _edit(path: Path, old: str, new: str) -> None:
    path.write_text(path.read_text().replace(old, new, 1))


def _rewrite_matches(folder: Path, fn) -> None:
    p = folder / "matches.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(fn(lines)) + "\n")


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (
            lambda f: _rewrite_matches(f, lambda ls: [ls[0], ls[3], ls[1], ls[2], *ls[4:]]),
            r"matches\.csv: row 3: field 'query_stamp_s'.*decrease",
        ),
        (
            lambda f: _rewrite_matches(f, lambda ls: [ls[0].replace("score", "sc"), *ls[1:]]),
            r"matches\.csv: row 1: missing column 'score'",
        ),
        (
            lambda f: _rewrite_matches(f, lambda ls: [*ls[:2], ls[2].replace("0.4", "nan"), *ls[3:]]),
            r"row 3: field 'score': expected a finite",
        ),
        (
            lambda f: _rewrite_matches(f, lambda ls: [*ls[:2], ls[2].replace("30.0", "99.0"), *ls[3:]]),
            r"row 3: field 'reference_stamp_s': 99\.0 lies outside the reference",
        ),
        (
            lambda f: _rewrite_matches(f, lambda ls: [*ls[:2], ls[2].replace("30.0", "30.5"), *ls[3:]]),
            r"row 3: field 'reference_stamp_s': 30\.5 is not a stamp",
        ),
        (
            lambda f: _rewrite_matches(f, lambda ls: [*ls, "99.0,3.0,0.5"]),
            r"row 8: field 'query_stamp_s': 99\.0 lies outside the odometry",
        ),
        (lambda f: _rewrite_matches(f, lambda ls: [*ls, "11.0,12.0,0.5"]), r"row 8: .*same reference twice"),
        (
            lambda f: _rewrite_matches(f, lambda ls: [*ls, "12.0,abc,0.5"]),
            r"row 8: field 'reference_stamp_s': expected a number",
        ),
        (
            lambda f: _edit(f / "reference.tum", "\n3.0", "\n1.5"),
            r"reference\.tum: row 4: field 't': stamps must increase",
        ),
        (lambda f: _edit(f / META_NAME, '"similarity"', '"likeness"'), r"field 'matches.score'"),
        (lambda f: (f / "ground_truth.tum").unlink(), r"ground_truth\.tum: no such file"),
    ],
)
def test_damage_is_one_line_naming_file_row_and_field(tmp_path: Path, damage, message: str) -> None:
    folder = _write(tmp_path)
    damage(folder)
    with pytest.raises(DataError, match=message) as err:
        read_matched_log(folder)
    assert "\n" not in str(err.value)


def test_velocity_variances_need_the_noise_choice_and_reference_ids_are_checked(tmp_path: Path) -> None:
    folder = _write(tmp_path, velocities=True)
    meta = json.loads((folder / META_NAME).read_text())
    del meta["odometry"]["noise"]
    (folder / META_NAME).write_text(json.dumps(meta))
    with pytest.raises(DataError, match="missing field 'noise'"):
        read_matched_log(folder)
    ids = {"reference_id": np.array([2, 30, 7, 11, 12, 41])}
    folder = write_matched_log(
        tmp_path / "ids",
        _square(),
        {"query_stamp_s": np.array([2.5, 2.5, 7.25, 11.0, 11.0, 11.0]), "score": np.ones(6), **ids},
        odometry_poses=_square(),
    )
    with pytest.raises(DataError, match=r"row 7: field 'reference_id': 41\.0 is not a row"):
        read_matched_log(folder)


def test_tum_reader_reads_yaw_and_refuses_short_lines(tmp_path: Path) -> None:
    p = tmp_path / "a.tum"
    p.write_text("# t x y z qx qy qz qw\n0 1 2 0 0 0 0.7071068 0.7071068\n1 1 2 0 0 0 1 0\n")
    t, xy, rows = read_tum(p)
    np.testing.assert_allclose(xy[:, 2], [np.pi / 2, np.pi], atol=1e-6)
    np.testing.assert_array_equal(rows, [2, 3])
    p.write_text("0 1 2 0 0 0 1\n")
    with pytest.raises(DataError, match=r"a\.tum: row 1: expected 8 values"):
        read_tum(p)


def test_an_odometry_spike_in_a_matched_log_is_refused_unless_its_limit_is_raised(tmp_path):
    """Odometry enters here as from a bag: a 1 km step between two frames is refused naming the file and row."""
    folder = _write(tmp_path)
    odo = folder / "odometry.tum"
    rows = [line.split() for line in odo.read_text().splitlines()]
    for r in rows:
        if float(r[0]) >= 8.0:  # between the frames at 7.25 s and 11 s
            r[1] = repr(float(r[1]) + 1000.0)
    odo.write_text("\n".join(" ".join(r) for r in rows) + "\n")
    with pytest.raises(DataError, match=r"odometry.tum: odometry at row \d+ .* max_speed = 5"):
        read_matched_log(folder)
    meta = json.loads((folder / "matched_log.json").read_text())
    meta["odometry"]["max_speed"] = 1e6
    (folder / "matched_log.json").write_text(json.dumps(meta))
    assert len(read_matched_log(folder).times_s) > 0
