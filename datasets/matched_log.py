"""Matched logs: place matches and odometry from a VPR front end that ran elsewhere, as one folder of plain files.

A matched log is a folder (``docs/matched_logs.md`` has a worked example)::

    matched_log.json   what the other files are, the score direction, the units, the tolerance
    reference.tum      reference poses, TUM (``t x y z qx qy qz qw``): where each reference place is
    odometry.tum       query odometry as TUM poses in its own frame, or
    odometry.csv       query odometry as body-frame velocities (``stamp_s,vx_mps,vy_mps,wz_radps`` and optionally
                       ``var_vx,var_vy,var_wz``) with the noise read as a rate or per sample
    matches.csv        ``query_stamp_s`` and ``reference_stamp_s`` (or ``reference_id``, a 0-based row of the
                       reference file), ``score``, optionally ``rank``: several candidates per query frame
    ground_truth.tum   query ground truth in the reference's frame, TUM (optional)

The query frames are the distinct query stamps of the matches: every frame has at least one candidate, and the
odometry and ground truth are interpolated to those stamps (odometry velocities are integrated), since a front end
stamps its keyframes on neither the odometry's nor the ground truth's clock grid. Every file is checked as it is
read; a damaged or inconsistent file raises one :class:`~vprfuse.errors.DataError` naming the file, the row and the
field.

One module, over 500 lines, because reader, writer and checks share one schema: split, they would drift apart.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vprfuse.errors import ConfigError, DataError
from vprfuse.fileio import atomic_dir

__all__ = [
    "FORMAT",
    "META_NAME",
    "MatchedLog",
    "integrate_velocities",
    "read_matched_log",
    "read_tum",
    "write_matched_log",
]

#: The format tag of ``matched_log.json``.
FORMAT = "vprfuse-matched-log/1"
#: The metadata file's name inside the folder.
META_NAME = "matched_log.json"
#: Score directions: larger is a better match (``similarity``) or smaller is (``distance``).
SCORE_DIRECTIONS = ("similarity", "distance")
#: How velocity variances are read: ``rate`` (variance per second: a displacement's variance grows as var * dt,
#: white noise) or ``per_sample`` (each sample's velocity error is held over its interval: var * dt²).
NOISE_KINDS = ("rate", "per_sample")
#: Default tolerance (s) for a match's reference stamp to name a reference row.
DEFAULT_STAMP_TOLERANCE_S = 1e-3
_VELOCITY_COLUMNS = ("stamp_s", "vx_mps", "vy_mps", "wz_radps")
_VARIANCE_COLUMNS = ("var_vx", "var_vy", "var_wz")


@dataclass
class MatchedLog:
    """A matched log read and checked: query frames with odometry, the reference, and every candidate.

    Parameters
    ----------
    times_s : ndarray, shape (N,)
        Query frame stamps, s, strictly increasing (the distinct query stamps of the matches).
    odom_xyyaw : ndarray, shape (N, 3)
        Query odometry pose at each frame (x m, y m, yaw rad), odometry frame.
    ref_times_s : ndarray, shape (R,)
        Reference stamps, s.
    ref_xyyaw : ndarray, shape (R, 3)
        Reference poses in the map frame (x m, y m, yaw rad).
    match_frame : ndarray of int, shape (M,)
        Query frame of each candidate (ascending).
    match_ref : ndarray of int, shape (M,)
        Reference row of each candidate.
    match_score : ndarray, shape (M,)
        The front end's score, as given.
    match_rank : ndarray of int, shape (M,)
        1-based rank within its frame (the file's, or by score where the file has none).
    score_direction : {"similarity", "distance"}
    tolerance_m : float
        Localization tolerance, m.
    gt_xyyaw : ndarray, shape (N, 3), optional
        Query ground truth at each frame, map frame.
    odom_covariance : ndarray, shape (N, 3, 3), optional
        Cumulative odometry pose covariance at each frame (m², m·rad, rad²), where the odometry carried variances.
    metadata : dict
        The metadata file's contents and provenance.
    source : str
        The folder read.
    """

    times_s: np.ndarray
    odom_xyyaw: np.ndarray
    ref_times_s: np.ndarray
    ref_xyyaw: np.ndarray
    match_frame: np.ndarray
    match_ref: np.ndarray
    match_score: np.ndarray
    match_rank: np.ndarray
    score_direction: str
    tolerance_m: float
    gt_xyyaw: np.ndarray | None = None
    odom_covariance: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def __len__(self) -> int:
        return int(self.times_s.shape[0])

    @property
    def goodness(self) -> np.ndarray:
        """Each candidate's score oriented so that larger is better, shape (M,)."""
        return self.match_score if self.score_direction == "similarity" else -self.match_score

    @property
    def frame_start(self) -> np.ndarray:
        """Offset of each frame's first candidate in the match arrays, shape (N + 1,) (the last is M)."""
        return np.searchsorted(self.match_frame, np.arange(len(self) + 1), side="left")

    @property
    def best(self) -> np.ndarray:
        """Index (into the match arrays) of each frame's best candidate, shape (N,); first on equal scores."""
        order = np.lexsort((np.arange(len(self.match_frame)), -self.goodness, self.match_frame))
        return order[self.frame_start[:-1]]

    def window(self, t0_s: float, t1_s: float) -> MatchedLog:
        """The frames with ``t0_s <= t < t1_s`` (s) and their candidates, against the same reference."""
        keep = (self.times_s >= t0_s) & (self.times_s < t1_s)
        if not keep.any():
            raise ConfigError(f"matched log {self.source}: no query frame lies in [{t0_s}, {t1_s}) s")
        idx = np.flatnonzero(keep)
        new = np.full(len(self), -1)
        new[idx] = np.arange(idx.size)
        m = keep[self.match_frame]

        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[idx]

        return MatchedLog(
            times_s=self.times_s[idx],
            odom_xyyaw=self.odom_xyyaw[idx],
            ref_times_s=self.ref_times_s,
            ref_xyyaw=self.ref_xyyaw,
            match_frame=new[self.match_frame[m]],
            match_ref=self.match_ref[m],
            match_score=self.match_score[m],
            match_rank=self.match_rank[m],
            score_direction=self.score_direction,
            tolerance_m=self.tolerance_m,
            gt_xyyaw=take(self.gt_xyyaw),
            odom_covariance=take(self.odom_covariance),
            metadata={**self.metadata, "window_s": [float(t0_s), float(t1_s)]},
            source=self.source,
        )


# ---------------------------------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------------------------------
def _f(v: float) -> str:
    """A number for a message."""
    return repr(float(v))


def _number(path: Path, row: int, name: str, text: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise DataError(f"{path}: row {row}: field '{name}': expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise DataError(f"{path}: row {row}: field '{name}': expected a finite number, got {text!r}")
    return v


def _strictly_increasing(path: Path, rows: np.ndarray, stamps: np.ndarray, name: str) -> None:
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise DataError(
            f"{path}: row {int(rows[k])}: field '{name}': stamps must increase strictly, "
            f"{_f(stamps[k])} follows {_f(stamps[k - 1])}"
        )


def read_tum(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A TUM trajectory file (``t x y z qx qy qz qw``, ``#`` comments), checked.

    Returns
    -------
    times_s : ndarray, shape (K,)
        Strictly increasing stamps, s.
    xyyaw : ndarray, shape (K, 3)
        x, y (m) and the yaw of the quaternion about z (rad).
    rows : ndarray of int, shape (K,)
        The 1-based line of each pose (for messages).

    Raises
    ------
    DataError
        Missing file, a line without 8 numbers, a non-finite or zero quaternion, unsorted stamps, no pose at all.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such file (a TUM trajectory was expected)")
    names = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
    vals, rows = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for i, line in enumerate(fh, start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 8:
                raise DataError(f"{path}: row {i}: expected 8 values (t x y z qx qy qz qw), got {len(parts)}")
            vals.append([_number(path, i, n, p) for n, p in zip(names, parts, strict=True)])
            rows.append(i)
    if not vals:
        raise DataError(f"{path}: holds no pose (a TUM trajectory was expected)")
    a = np.asarray(vals, dtype=np.float64)
    r = np.asarray(rows, dtype=np.int64)
    qn = np.linalg.norm(a[:, 4:8], axis=1)
    if np.any(qn < 1e-9):
        k = int(np.flatnonzero(qn < 1e-9)[0])
        raise DataError(f"{path}: row {r[k]}: field 'qx..qw': the quaternion is zero")
    _strictly_increasing(path, r, a[:, 0], "t")
    qx, qy, qz, qw = (a[:, 4 + c] / qn for c in range(4))
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return a[:, 0], np.column_stack([a[:, 1], a[:, 2], yaw]), r


def _read_csv(
    path: Path, required: tuple[str, ...], optional: tuple[str, ...] = (), alternatives: tuple[str, ...] = ()
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Numeric columns of a CSV file with a header; ``alternatives``: exactly one of these columns is required."""
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataError(f"{path}: is empty; expected a header row with {', '.join(required)}") from None
        for name in required:
            if name not in header:
                raise DataError(f"{path}: row 1: missing column '{name}' (header: {', '.join(header)})")
        if alternatives and sum(a in header for a in alternatives) != 1:
            raise DataError(f"{path}: row 1: expected exactly one of the columns {' or '.join(alternatives)}")
        wanted = [c for c in (*required, *alternatives, *optional) if c in header]
        col = {c: header.index(c) for c in wanted}
        data: dict[str, list[float]] = {c: [] for c in wanted}
        rows: list[int] = []
        for row in reader:
            i = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise DataError(f"{path}: row {i}: {len(row)} fields, the header has {len(header)}")
            for c, j in col.items():
                data[c].append(_number(path, i, c, row[j].strip()))
            rows.append(i)
    if not rows:
        raise DataError(f"{path}: holds no data rows")
    return {c: np.asarray(v, dtype=np.float64) for c, v in data.items()}, np.asarray(rows, dtype=np.int64)


def integrate_velocities(
    stamps_s: np.ndarray,
    velocity: np.ndarray,
    at_s: np.ndarray,
    variance: np.ndarray | None = None,
    noise: str = "rate",
) -> tuple[np.ndarray, np.ndarray | None]:
    """Dead-reckon body-frame velocities to poses at the times ``at_s``.

    Each sample's velocity holds from its stamp to the next (the last sample holds to its own stamp only); the
    heading of a step is its midpoint heading.

    Parameters
    ----------
    stamps_s : ndarray, shape (K,)
        Strictly increasing sample stamps, s.
    velocity : ndarray, shape (K, 3)
        vx (m/s), vy (m/s), wz (rad/s) in the body frame.
    at_s : ndarray, shape (N,)
        Times within ``[stamps_s[0], stamps_s[-1]]``, s, ascending.
    variance : ndarray, shape (K, 3), optional
        Variances of vx, vy, wz; read per ``noise``.
    noise : {"rate", "per_sample"}
        ``"rate"``: var is per second, a step of dt s adds var * dt (m², rad²); ``"per_sample"``: var * dt².

    Returns
    -------
    xyyaw : ndarray, shape (N, 3)
        Poses from (0, 0, 0) at ``stamps_s[0]`` (yaw unwrapped, rad).
    covariance : ndarray, shape (N, 3, 3) or None
        Cumulative pose covariance: each step's body-frame covariance rotated into the odometry frame by the
        step's heading and summed, so that its growth between two frames is exactly their steps' noise.
    """
    if noise not in NOISE_KINDS:
        raise ConfigError(f"odometry noise must be one of {', '.join(NOISE_KINDS)}, got {noise!r}")
    t = np.asarray(stamps_s, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64)
    q = np.asarray(at_s, dtype=np.float64)
    k = len(t)
    # poses at every sample stamp
    dt = np.diff(t)
    yaw = np.concatenate([[0.0], np.cumsum(v[:-1, 2] * dt)])
    mid = yaw[:-1] + 0.5 * v[:-1, 2] * dt
    c, s = np.cos(mid), np.sin(mid)
    dx = (c * v[:-1, 0] - s * v[:-1, 1]) * dt
    dy = (s * v[:-1, 0] + c * v[:-1, 1]) * dt
    x = np.concatenate([[0.0], np.cumsum(dx)])
    y = np.concatenate([[0.0], np.cumsum(dy)])
    # then the partial step from the last sample at or before each time
    j = np.clip(np.searchsorted(t, q, side="right") - 1, 0, k - 1)
    h = q - t[j]
    mid_q = yaw[j] + 0.5 * v[j, 2] * h
    cq, sq = np.cos(mid_q), np.sin(mid_q)
    out = np.column_stack(
        [
            x[j] + (cq * v[j, 0] - sq * v[j, 1]) * h,
            y[j] + (sq * v[j, 0] + cq * v[j, 1]) * h,
            yaw[j] + v[j, 2] * h,
        ]
    )
    if variance is None:
        return out, None
    var = np.asarray(variance, dtype=np.float64)

    def step_cov(var_rows: np.ndarray, length: np.ndarray, heading: np.ndarray) -> np.ndarray:
        scale = length if noise == "rate" else length**2
        body = var_rows * scale[:, None]
        ch, sh = np.cos(heading), np.sin(heading)
        cov = np.zeros((len(length), 3, 3))
        cov[:, 0, 0] = ch * ch * body[:, 0] + sh * sh * body[:, 1]
        cov[:, 1, 1] = sh * sh * body[:, 0] + ch * ch * body[:, 1]
        cov[:, 0, 1] = cov[:, 1, 0] = ch * sh * (body[:, 0] - body[:, 1])
        cov[:, 2, 2] = body[:, 2]
        return cov

    per_step = step_cov(var[:-1], dt, mid)
    cum = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(per_step, axis=0)])
    return out, cum[j] + step_cov(var[j], h, mid_q)


def _interpolate_poses(times: np.ndarray, xyyaw: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Linear in x, y and in the unwrapped yaw."""
    yaw = np.unwrap(xyyaw[:, 2])
    return np.column_stack(
        [np.interp(at, times, xyyaw[:, 0]), np.interp(at, times, xyyaw[:, 1]), np.interp(at, times, yaw)]
    )


def _meta_field(
    meta: Mapping[str, Any], path: Path, name: str, kinds: type | tuple[type, ...], default: Any = ...
) -> Any:
    if name not in meta:
        if default is ...:
            raise DataError(f"{path}: missing field '{name}'")
        return default
    value = meta[name]
    if not isinstance(value, kinds) or isinstance(value, bool):
        raise DataError(f"{path}: field '{name}': expected {kinds}, got {value!r}")
    return value


def _member(folder: Path, meta_path: Path, field_name: str, name: str) -> Path:
    p = Path(name)
    if p.is_absolute() or ".." in p.parts:
        raise DataError(f"{meta_path}: field '{field_name}': {name!r} must be a file name inside the log's folder")
    return folder / p


def _cover(path: Path, what: str, times: np.ndarray, frames: np.ndarray, rows: np.ndarray, mpath: Path) -> None:
    """Every frame stamp must lie within the span of ``times`` (no extrapolation)."""
    out = (frames < times[0] - 1e-9) | (frames > times[-1] + 1e-9)
    if out.any():
        k = int(np.flatnonzero(out)[0])
        raise DataError(
            f"{mpath}: row {int(rows[k])}: field 'query_stamp_s': {_f(frames[k])} lies outside the {what} in "
            f"{path.name} ([{_f(times[0])}, {_f(times[-1])}] s)"
        )


def read_matched_log(folder: str | os.PathLike[str], noise: str | None = None) -> MatchedLog:
    """Read and check a matched-log folder (see the module docstring).

    Parameters
    ----------
    folder : path-like
    noise : {"rate", "per_sample"}, optional
        How the odometry's velocity variances are read, overriding ``odometry.noise`` of ``matched_log.json``
        (``"rate"``: variance per second, white noise; ``"per_sample"``: each sample's error held over its
        interval). Default: the file's.

    Raises
    ------
    DataError
        A missing or damaged file, a missing column or field, a non-number, NaN scores, unsorted stamps, a match to a
        reference stamp or id that is not in the reference, a query frame outside the odometry or the ground truth.
    """
    if noise is not None and noise not in NOISE_KINDS:
        raise ConfigError(f"matched log: odometry noise must be one of {', '.join(NOISE_KINDS)}, got {noise!r}")
    folder = Path(folder)
    mpath = folder / META_NAME
    if not mpath.is_file():
        raise DataError(f"{folder}: not a matched log (no {META_NAME})")
    try:
        meta = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{mpath}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DataError(f"{mpath}: expected a JSON object")
    if meta.get("format") != FORMAT:
        raise DataError(f"{mpath}: field 'format': expected {FORMAT!r}, got {meta.get('format')!r}")
    ref_path = _member(folder, mpath, "reference", _meta_field(meta, mpath, "reference", str))
    odo = _meta_field(meta, mpath, "odometry", dict)
    mt = _meta_field(meta, mpath, "matches", dict)
    gt_name = _meta_field(meta, mpath, "ground_truth", (str, type(None)), None)
    tol = float(_meta_field(meta, mpath, "tolerance_m", (int, float), 1.0))
    if not (math.isfinite(tol) and tol > 0):
        raise DataError(f"{mpath}: field 'tolerance_m': expected a positive distance in metres, got {tol!r}")
    stamp_tol = float(_meta_field(meta, mpath, "stamp_tolerance_s", (int, float), DEFAULT_STAMP_TOLERANCE_S))
    direction = _meta_field(mt, mpath, "score", str)
    if direction not in SCORE_DIRECTIONS:
        raise DataError(
            f"{mpath}: field 'matches.score': expected one of {', '.join(SCORE_DIRECTIONS)}, got {direction!r}"
        )

    ref_t, ref_xyyaw, _ = read_tum(ref_path)

    # matches
    match_path = _member(folder, mpath, "matches.file", _meta_field(mt, mpath, "file", str))
    cols, rows = _read_csv(
        match_path, ("query_stamp_s", "score"), ("rank",), alternatives=("reference_stamp_s", "reference_id")
    )
    q = cols["query_stamp_s"]
    bad = np.flatnonzero(np.diff(q) < 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise DataError(
            f"{match_path}: row {rows[k]}: field 'query_stamp_s': query stamps must not decrease, {_f(q[k])} follows "
            f"{_f(q[k - 1])}"
        )
    if "reference_id" in cols:
        rid = cols["reference_id"]
        wrong = (rid != np.round(rid)) | (rid < 0) | (rid >= len(ref_t))
        if wrong.any():
            k = int(np.flatnonzero(wrong)[0])
            raise DataError(
                f"{match_path}: row {rows[k]}: field 'reference_id': {_f(rid[k])} is not a row of {ref_path.name} "
                f"(0 to {len(ref_t) - 1})"
            )
        match_ref = rid.astype(np.int64)
    else:
        rs = cols["reference_stamp_s"]
        outside = (rs < ref_t[0] - stamp_tol) | (rs > ref_t[-1] + stamp_tol)
        if outside.any():
            k = int(np.flatnonzero(outside)[0])
            raise DataError(
                f"{match_path}: row {rows[k]}: field 'reference_stamp_s': {_f(rs[k])} lies outside the reference "
                f"{ref_path.name} ([{_f(ref_t[0])}, {_f(ref_t[-1])}] s)"
            )
        j = np.clip(np.searchsorted(ref_t, rs), 1, len(ref_t) - 1) if len(ref_t) > 1 else np.zeros(len(rs), int)
        if len(ref_t) > 1:
            j = np.where(np.abs(ref_t[j - 1] - rs) <= np.abs(ref_t[j] - rs), j - 1, j)
        off = np.abs(ref_t[j] - rs) > stamp_tol
        if off.any():
            k = int(np.flatnonzero(off)[0])
            raise DataError(
                f"{match_path}: row {rows[k]}: field 'reference_stamp_s': {_f(rs[k])} is not a stamp of "
                f"{ref_path.name} (nearest {_f(ref_t[j[k]])}, tolerance {stamp_tol:g} s)"
            )
        match_ref = j.astype(np.int64)
    score = cols["score"]
    times, frame = np.unique(q, return_inverse=True)
    if "rank" in cols:
        rank = cols["rank"]
        wrong = (rank != np.round(rank)) | (rank < 1)
        if wrong.any():
            k = int(np.flatnonzero(wrong)[0])
            raise DataError(f"{match_path}: row {rows[k]}: field 'rank': expected an integer >= 1, got {_f(rank[k])}")
        rank = rank.astype(np.int64)
    else:
        good = score if direction == "similarity" else -score
        order = np.lexsort((np.arange(len(q)), -good, frame))
        start = np.searchsorted(frame[order], frame[order], side="left")
        rank = np.empty(len(q), dtype=np.int64)
        rank[order] = np.arange(len(q)) - start + 1
    pair = frame * len(ref_t) + match_ref
    _, first, counts = np.unique(pair, return_index=True, return_counts=True)
    if np.any(counts > 1):
        dup = np.sort(np.flatnonzero(~np.isin(np.arange(len(pair)), first)))[0]
        raise DataError(
            f"{match_path}: row {rows[dup]}: field 'reference': the same query frame matches the same reference twice"
        )
    # the first row of each frame, for messages about the frame
    frame_rows = rows[np.searchsorted(frame, np.arange(len(times)))]

    # odometry
    kind = _meta_field(odo, mpath, "kind", str)
    odo_path = _member(folder, mpath, "odometry.file", _meta_field(odo, mpath, "file", str))
    cov = None
    if kind == "poses":
        ot, oxy, _ = read_tum(odo_path)
        _cover(odo_path, "odometry", ot, times, frame_rows, match_path)
        odom = _interpolate_poses(ot, oxy, times)
    elif kind == "velocities":
        vc, vrows = _read_csv(odo_path, _VELOCITY_COLUMNS, _VARIANCE_COLUMNS)
        _strictly_increasing(odo_path, vrows, vc["stamp_s"], "stamp_s")
        have = [c in vc for c in _VARIANCE_COLUMNS]
        if any(have) and not all(have):
            missing = [c for c, h in zip(_VARIANCE_COLUMNS, have, strict=True) if not h]
            raise DataError(f"{odo_path}: row 1: missing column '{missing[0]}' (give all of var_vx, var_vy, var_wz)")
        var = None
        given_noise, noise = noise, "rate"
        if all(have):
            var = np.column_stack([vc[c] for c in _VARIANCE_COLUMNS])
            neg = np.flatnonzero((var < 0).any(axis=1))
            if neg.size:
                raise DataError(f"{odo_path}: row {vrows[neg[0]]}: field 'var_*': variances must be >= 0")
            noise = _meta_field(odo, mpath, "noise", str) if given_noise is None else given_noise
            if noise not in NOISE_KINDS:
                raise DataError(
                    f"{mpath}: field 'odometry.noise': expected one of {', '.join(NOISE_KINDS)}, got {noise!r}"
                )
        _cover(odo_path, "odometry", vc["stamp_s"], times, frame_rows, match_path)
        vel = np.column_stack([vc[c] for c in _VELOCITY_COLUMNS[1:]])
        odom, cov = integrate_velocities(vc["stamp_s"], vel, times, var, noise)
    else:
        raise DataError(f"{mpath}: field 'odometry.kind': expected 'poses' or 'velocities', got {kind!r}")
    # odometry enters here as it does from a bag: the same plausibility limits between frames, which the
    # matched_log.json may raise ('odometry.max_speed', m/s; 'odometry.max_yaw_rate', rad/s)
    from vprfuse.datasets.bags.motion import MAX_SPEED_MPS, MAX_YAW_RATE_RPS, check_row_motion
    from vprfuse.datasets.bags.stamps import seconds_to_ns

    limits = [
        float(_meta_field(odo, mpath, k, (int, float), d))
        for k, d in (("max_speed", MAX_SPEED_MPS), ("max_yaw_rate", MAX_YAW_RATE_RPS))
    ]
    if not all(v > 0 for v in limits):
        raise DataError(f"{mpath}: fields 'odometry.max_speed' and 'odometry.max_yaw_rate' must be positive")
    base = 0.0 if times.size == 0 or times[0] >= 0 else float(times[0])  # stamps may be negative
    check_row_motion(odo_path, "odometry", seconds_to_ns(times - base), odom, *limits)

    gt = None
    if gt_name is not None:
        gt_path = _member(folder, mpath, "ground_truth", gt_name)
        gt_t, gt_xy, _ = read_tum(gt_path)
        _cover(gt_path, "ground truth", gt_t, times, frame_rows, match_path)
        gt = _interpolate_poses(gt_t, gt_xy, times)

    return MatchedLog(
        times_s=times,
        odom_xyyaw=odom,
        ref_times_s=ref_t,
        ref_xyyaw=ref_xyyaw,
        match_frame=frame.astype(np.int64),
        match_ref=match_ref,
        match_score=score,
        match_rank=rank,
        score_direction=direction,
        tolerance_m=tol,
        gt_xyyaw=gt,
        odom_covariance=cov,
        metadata={**meta, "odometry_noise_read": noise if cov is not None else None},
        source=str(folder),
    )


# ---------------------------------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------------------------------
def _tum_lines(times: np.ndarray, xyyaw: np.ndarray) -> str:
    half = 0.5 * np.asarray(xyyaw[:, 2], dtype=np.float64)
    lines = [
        f"{t:.9f} {x:.6f} {y:.6f} 0 0 0 {math.sin(h):.9f} {math.cos(h):.9f}"
        for t, x, y, h in zip(times, xyyaw[:, 0], xyyaw[:, 1], half, strict=True)
    ]
    return "\n".join(lines) + "\n"


def write_matched_log(
    out: str | os.PathLike[str],
    reference: tuple[np.ndarray, np.ndarray],
    matches: Mapping[str, np.ndarray],
    velocities: Mapping[str, np.ndarray] | None = None,
    odometry_poses: tuple[np.ndarray, np.ndarray] | None = None,
    ground_truth: tuple[np.ndarray, np.ndarray] | None = None,
    score: str = "similarity",
    noise: str | None = None,
    tolerance_m: float = 1.0,
    extra: Mapping[str, Any] | None = None,
    replace: bool = False,
) -> Path:
    """Write a matched-log folder whole or not at all (an output folder of vprfuse, with its marker).

    Parameters
    ----------
    out : path-like
        The folder to create (``replace``: replace one vprfuse wrote).
    reference : (ndarray (R,), ndarray (R, 3))
        Reference stamps (s) and poses (x m, y m, yaw rad).
    matches : mapping
        ``query_stamp_s`` (M,), ``reference_stamp_s`` or ``reference_id`` (M,), ``score`` (M,), optionally
        ``rank`` (M,); rows sorted by query stamp.
    velocities : mapping, optional
        ``stamp_s, vx_mps, vy_mps, wz_radps`` and optionally ``var_vx, var_vy, var_wz`` (K,) each; or
    odometry_poses : (ndarray (K,), ndarray (K, 3)), optional
        Odometry poses; exactly one of the two.
    ground_truth : (ndarray (G,), ndarray (G, 3)), optional
    score : {"similarity", "distance"}
    noise : {"rate", "per_sample"}, optional
        How the velocity variances are read (required with variances).
    tolerance_m : float
    extra : mapping, optional
        Further provenance for ``matched_log.json``.
    """
    if (velocities is None) == (odometry_poses is None):
        raise ConfigError("write_matched_log: give exactly one of 'velocities' and 'odometry_poses'")
    if score not in SCORE_DIRECTIONS:
        raise ConfigError(f"write_matched_log: 'score' must be one of {', '.join(SCORE_DIRECTIONS)}, got {score!r}")
    ref_col = "reference_stamp_s" if "reference_stamp_s" in matches else "reference_id"
    mcols = ["query_stamp_s", ref_col, "score", *(["rank"] if "rank" in matches else [])]
    meta: dict[str, Any] = {
        "format": FORMAT,
        "reference": "reference.tum",
        "matches": {"file": "matches.csv", "score": score},
        "tolerance_m": float(tolerance_m),
        "units": {"time": "s", "length": "m", "angle": "rad"},
    }
    if velocities is not None:
        vcols = [c for c in (*_VELOCITY_COLUMNS, *_VARIANCE_COLUMNS) if c in velocities]
        meta["odometry"] = {"kind": "velocities", "file": "odometry.csv"}
        if any(c in velocities for c in _VARIANCE_COLUMNS):
            if noise not in NOISE_KINDS:
                raise ConfigError(f"write_matched_log: 'noise' must be one of {', '.join(NOISE_KINDS)} with variances")
            meta["odometry"]["noise"] = noise
    else:
        meta["odometry"] = {"kind": "poses", "file": "odometry.tum"}
    if ground_truth is not None:
        meta["ground_truth"] = "ground_truth.tum"
    meta.update(dict(extra or {}))

    def fmt(c: str, v: float) -> str:
        return str(int(v)) if c in ("reference_id", "rank") else repr(float(v))

    with atomic_dir(out, replace=replace, marker=True) as tmp:
        (tmp / "reference.tum").write_text(_tum_lines(*reference))
        lines = [",".join(mcols)]
        arrays = [np.asarray(matches[c]) for c in mcols]
        lines += [",".join(fmt(c, a[i]) for c, a in zip(mcols, arrays, strict=True)) for i in range(len(arrays[0]))]
        (tmp / "matches.csv").write_text("\n".join(lines) + "\n")
        if velocities is not None:
            arrays = [np.asarray(velocities[c], dtype=np.float64) for c in vcols]
            lines = [",".join(vcols)] + [",".join(repr(float(a[i])) for a in arrays) for i in range(len(arrays[0]))]
            (tmp / "odometry.csv").write_text("\n".join(lines) + "\n")
        else:
            assert odometry_poses is not None  # exactly one of the two, checked above
            (tmp / "odometry.tum").write_text(_tum_lines(*odometry_poses))
        if ground_truth is not None:
            (tmp / "ground_truth.tum").write_text(_tum_lines(*ground_truth))
        (tmp / META_NAME).write_text(json.dumps(meta, indent=2) + "\n")
    return Path(out)
