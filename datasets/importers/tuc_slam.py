"""The TUC SLAM dataset (TU Chemnitz) as a matched log: localization against the robot's own earlier path.

A sequence comes as two text files, one measurement a line: the input (``odom2 t vx vy wz var_vx var_vy var_wz``,
body-frame velocities with their variances, and ``loop t1 t2 score``, an image place match of the keyframe at t1
with the earlier keyframe at t2, similarity in [0, 1]) and the ground truth (``point2 t x y`` and ``angle t yaw``).

The casting: the reference is the robot's ground-truth path (every ground-truth stamp, and each t2 interpolated on
it); a match ``(t1, t2)`` is a candidate VPR fix for the query frame at t1, placed at the position at t2. A match
only counts as place recognition where the robot has left the place and come back: matches under ``min_gap_s``
apart in time, or with under ``min_travel_m`` of odometry travelled between t2 and t1 (standing still), are delayed
ground truth and are excluded (defaults 10 s and 5 m); so are the few matches whose stamps fall after the last
odometry or ground-truth sample (each count is recorded in ``matched_log.json``). The distance travelled is the
wheel odometry's, not the ground truth's, so the rule uses only what the robot knows. Loop stamps lie on neither
the odometry's nor the ground truth's grid; the matched-log reader interpolates (integrates the velocities) to them.

The file's variances are written with the noise read as a rate (``"rate"``: per second, so a step of dt s adds
var * dt); read per sample (var * dt² for a 0.1 s sample) they make the odometry ten times too confident.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from vprfuse.datasets.matched_log import NOISE_KINDS, write_matched_log
from vprfuse.errors import ConfigError, DataError

__all__ = ["DEFAULT_MIN_GAP_S", "DEFAULT_MIN_TRAVEL_M", "import_tuc_slam", "read_tuc_ground_truth", "read_tuc_input"]

#: Matches closer than this in time are excluded (s).
DEFAULT_MIN_GAP_S = 10.0
#: Matches with less odometry travelled between their two stamps are excluded (m).
DEFAULT_MIN_TRAVEL_M = 5.0
#: The largest share of matches that may lie outside the odometry and ground truth (then dropped, counted).
MAX_OUTSIDE = 0.01
_FIELDS = {"odom2": 8, "loop": 4, "point2": 8, "angle": 4}


def _read_records(path: Path, kinds: tuple[str, ...]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{kind: (values (K, n-1), line numbers (K,))}`` of a TUC text file, checked."""
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    vals: dict[str, list[list[float]]] = {k: [] for k in kinds}
    lines: dict[str, list[int]] = {k: [] for k in kinds}
    with open(path, encoding="utf-8", errors="replace") as fh:
        for i, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            kind = parts[0]
            if kind not in kinds:
                raise DataError(f"{path}: row {i}: field 'type': expected one of {', '.join(kinds)}, got {kind!r}")
            if len(parts) != _FIELDS[kind]:
                raise DataError(f"{path}: row {i}: a {kind} line has {_FIELDS[kind]} fields, this one {len(parts)}")
            try:
                row = [float(p) for p in parts[1:]]
            except ValueError:
                raise DataError(
                    f"{path}: row {i}: expected numbers after {kind!r}, got {' '.join(parts[1:])!r}"
                ) from None
            if not all(math.isfinite(v) for v in row):
                raise DataError(f"{path}: row {i}: a {kind} line holds NaN or infinite values")
            vals[kind].append(row)
            lines[kind].append(i)
    out = {}
    for k in kinds:
        a = np.asarray(vals[k], dtype=np.float64).reshape(-1, _FIELDS[k] - 1)
        out[k] = (a, np.asarray(lines[k], dtype=np.int64))
    return out


def _increasing(path: Path, kind: str, t: np.ndarray, rows: np.ndarray, strict: bool = True) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0 if strict else np.diff(t) < 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise DataError(f"{path}: row {rows[k]}: field 't': {kind} stamps must increase, {t[k]} follows {t[k - 1]}")


def read_tuc_input(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The input file: odometry ``(K, 7)`` (t, vx, vy, wz, var_vx, var_vy, var_wz), loops ``(M, 3)`` (t1, t2,
    score) and their line numbers."""
    path = Path(path)
    rec = _read_records(path, ("odom2", "loop"))
    odo, odo_rows = rec["odom2"]
    loops, loop_rows = rec["loop"]
    if len(odo) < 2:
        raise DataError(f"{path}: holds {len(odo)} odom2 lines; at least 2 are needed")
    if len(loops) == 0:
        raise DataError(f"{path}: holds no loop lines (no place matches)")
    _increasing(path, "odom2", odo[:, 0], odo_rows)
    _increasing(path, "loop", loops[:, 0], loop_rows, strict=False)
    neg = np.flatnonzero((odo[:, 4:] < 0).any(axis=1))
    if neg.size:
        raise DataError(f"{path}: row {odo_rows[neg[0]]}: field 'covariance': variances must be >= 0")
    later = np.flatnonzero(loops[:, 1] >= loops[:, 0])
    if later.size:
        raise DataError(f"{path}: row {loop_rows[later[0]]}: field 't2': must be earlier than t1 (an earlier keyframe)")
    return odo, loops, odo_rows, loop_rows


def read_tuc_ground_truth(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """The ground truth: stamps ``(G,)`` (s) and poses ``(G, 3)`` (x m, y m, yaw rad), yaw from the ``angle``
    lines interpolated to the position stamps (or the direction of travel where the file has none)."""
    path = Path(path)
    rec = _read_records(path, ("point2", "angle"))
    pts, prow = rec["point2"]
    ang, arow = rec["angle"]
    if len(pts) < 2:
        raise DataError(f"{path}: holds {len(pts)} point2 lines; at least 2 are needed")
    _increasing(path, "point2", pts[:, 0], prow)
    t = pts[:, 0]
    if len(ang):
        _increasing(path, "angle", ang[:, 0], arow)
        yaw = np.interp(t, ang[:, 0], np.unwrap(ang[:, 1]))
    else:
        d = np.gradient(pts[:, 1:3], axis=0)
        yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return t, np.column_stack([pts[:, 1], pts[:, 2], yaw])


def import_tuc_slam(
    input_path: str | os.PathLike[str],
    gt_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    min_gap_s: float = DEFAULT_MIN_GAP_S,
    min_travel_m: float = DEFAULT_MIN_TRAVEL_M,
    noise: str = "rate",
    tolerance_m: float = 1.0,
    replace: bool = False,
) -> Path:
    """Write a TUC SLAM sequence as a matched log (see the module docstring).

    Parameters
    ----------
    input_path, gt_path : path-like
        The sequence's ``*_Input.txt`` and ``*_GT.txt``.
    out : path-like
        The matched-log folder to write (whole or not at all).
    min_gap_s : float
        Matches with ``t1 - t2 < min_gap_s`` (s) are excluded.
    min_travel_m : float
        Matches with less wheel odometry travelled from t2 to t1 (m) are excluded.
    noise : {"rate", "per_sample"}
        How the odometry's variances are read.
    tolerance_m : float
        Localization tolerance recorded in the log, m.
    replace : bool
        Replace an existing output folder vprfuse wrote.

    Returns
    -------
    Path
        The folder written.

    Raises
    ------
    ConfigError
        A bad setting.
    DataError
        A damaged file, a loop stamp outside the odometry or the ground truth, no match left after the exclusion.
    """
    for name, value in (("min_gap_s", min_gap_s), ("min_travel_m", min_travel_m)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise ConfigError(f"import tuc-slam: argument '{name}' must be a number >= 0, got {value!r}")
    if noise not in NOISE_KINDS:
        raise ConfigError(f"import tuc-slam: argument 'noise' must be one of {', '.join(NOISE_KINDS)}, got {noise!r}")
    if isinstance(tolerance_m, bool) or not isinstance(tolerance_m, int | float) or not tolerance_m > 0:
        raise ConfigError(f"import tuc-slam: argument 'tolerance_m' must be a positive distance, got {tolerance_m!r}")
    input_path, gt_path = Path(input_path), Path(gt_path)
    odo, loops, _, loop_rows = read_tuc_input(input_path)
    gt_t, gt_xyyaw = read_tuc_ground_truth(gt_path)

    t1, t2, score = loops[:, 0], loops[:, 1], loops[:, 2]
    lo, hi = max(odo[0, 0], gt_t[0]), min(odo[-1, 0], gt_t[-1])
    outside = (t2 < lo) | (t1 > hi)
    # a sequence's last keyframes may come a few tenths of a second after its last odometry or ground truth: those
    # few matches cannot be placed and are dropped (counted); more than MAX_OUTSIDE of them is a damaged file
    if outside.mean() > MAX_OUTSIDE:
        k = int(np.flatnonzero(outside)[0])
        raise DataError(
            f"{input_path}: row {loop_rows[k]}: fields 't1', 't2': {int(outside.sum())} of {len(t1)} loop matches lie "
            f"outside the odometry and ground truth ([{lo}, {hi}] s); expected one clock for both files"
        )
    # wheel odometer (m) at any time: speed held from each sample to the next
    speed = np.hypot(odo[:-1, 1], odo[:-1, 2]) * np.diff(odo[:, 0])
    odometer = np.concatenate([[0.0], np.cumsum(speed)])
    travelled = np.interp(np.clip(t1, lo, hi), odo[:, 0], odometer) - np.interp(
        np.clip(t2, lo, hi), odo[:, 0], odometer
    )
    by_time = (t1 - t2) < min_gap_s
    by_travel = ~by_time & (travelled < min_travel_m)
    by_time &= ~outside
    by_travel &= ~outside
    keep = ~(by_time | by_travel | outside)
    if not keep.any():
        raise DataError(
            f"{input_path}: every one of its {len(t1)} loop matches is excluded (under {min_gap_s:g} s or "
            f"{min_travel_m:g} m apart); lower min_gap_s / min_travel_m"
        )
    t1, t2, score = t1[keep], t2[keep], score[keep]

    # the reference: the ground-truth path, with a row at every matched t2
    extra = np.unique(t2)
    j = np.clip(np.searchsorted(gt_t, extra), 1, len(gt_t) - 1)
    on_grid = np.minimum(np.abs(gt_t[j] - extra), np.abs(gt_t[j - 1] - extra)) < 1e-4
    ref_t = np.union1d(gt_t, extra[~on_grid])
    ref = np.column_stack([np.interp(ref_t, gt_t, gt_xyyaw[:, c]) for c in range(3)])

    velocities = {
        "stamp_s": odo[:, 0],
        "vx_mps": odo[:, 1],
        "vy_mps": odo[:, 2],
        "wz_radps": odo[:, 3],
        "var_vx": odo[:, 4],
        "var_vy": odo[:, 5],
        "var_wz": odo[:, 6],
    }
    extra_meta = {
        "source": {"importer": "tuc-slam", "input": str(input_path), "ground_truth": str(gt_path)},
        "casting": "localization against the robot's own earlier path: a match (t1, t2) is a fix for the frame at "
        "t1 at the ground-truth position at t2",
        "exclusion": {
            "min_gap_s": float(min_gap_s),
            "min_travel_m": float(min_travel_m),
            "travel": "wheel odometry path length from t2 to t1",
            "matches_read": len(loops),
            "excluded_by_time": int(by_time.sum()),
            "excluded_by_travel": int(by_travel.sum()),
            "excluded_outside_data": int(outside.sum()),
            "kept": int(keep.sum()),
        },
        "licence": "TUC SLAM dataset, P. Neubert, S. Schubert (TU Chemnitz), CC BY-NC-SA 4.0",
    }
    return write_matched_log(
        out,
        reference=(ref_t, ref),
        matches={"query_stamp_s": t1, "reference_stamp_s": t2, "score": score},
        velocities=velocities,
        ground_truth=(gt_t, gt_xyyaw),
        score="similarity",
        noise=noise,
        tolerance_m=float(tolerance_m),
        extra=extra_meta,
        replace=replace,
    )
