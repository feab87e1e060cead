"""History-of-Queries (HoQ): the paper's reference localizer (Claxton et al. 2024, Sec. III-C; docs/paper.md §6).

For each decision frame ``j`` the localizer looks back over at least ``history_m`` metres of wheel odometry, takes
the accepted (verified) VPR match with the smallest descriptor distance, and extrapolates from it along the
reference route by the odometry travelled since that match. With nothing accepted in the window it declines to
localize.

This module follows the authors' code (``generate_experiment2_dataset``, version ``ORIGINAL``), which produced the
published numbers; where it differs from the paper's text the docstrings say so.
"""

from __future__ import annotations

import numpy as np

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.observations import Estimate, VPRObservations

__all__ = [
    "first_decision_index",
    "hoq_windows",
    "hoq_best_in_window",
    "hoq_reference",
    "hoq_reference_loop",
    "localize_hoq_reference",
    "nearest_value_index",
]


# ---------------------------------------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------------------------------------
def _as_1d(name: str, a: np.ndarray, dtype: type, n: int | None = None) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 1:
        raise VprfuseError(f"hoq: argument '{name}' must be 1-D, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise VprfuseError(f"hoq: argument '{name}' has length {a.shape[0]}, expected {n} (one per query frame)")
    if dtype is bool:
        if a.dtype != bool:
            raise VprfuseError(f"hoq: argument '{name}' must be boolean accept flags, got dtype {a.dtype}")
        return a
    if dtype is int:
        if a.dtype.kind not in "iu":
            raise VprfuseError(f"hoq: argument '{name}' must hold integer indices, got dtype {a.dtype}")
        return a.astype(np.int64, copy=False)
    a = a.astype(np.float64, copy=False)
    if not np.all(np.isfinite(a)):
        rows = np.flatnonzero(~np.isfinite(a))[:5].tolist()
        raise VprfuseError(f"hoq: argument '{name}' has NaN or infinite values at rows {rows}")
    return a


def _check_monotone(name: str, a: np.ndarray) -> None:
    if a.size > 1 and np.any(np.diff(a) < 0):
        row = int(np.argmax(np.diff(a) < 0)) + 1
        raise VprfuseError(
            f"hoq: argument '{name}' must be a non-decreasing cumulative path length (m); row {row} decreases"
        )


def _check_positive(name: str, v: float, allow_zero: bool = False) -> float:
    v = float(v)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        kind = "non-negative" if allow_zero else "positive"
        raise VprfuseError(f"hoq: argument '{name}' must be a {kind} number of metres, got {v}")
    return v


# ---------------------------------------------------------------------------------------------------------------------
# building blocks
# ---------------------------------------------------------------------------------------------------------------------
def nearest_value_index(sorted_values: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """``argmin_k |sorted_values[k] - t|`` for every target, first index on ties, without an (N, n) matrix.

    Parameters
    ----------
    sorted_values : ndarray, shape (n,)
        Non-decreasing values (an odometer or a reference arc length, m); repeats allowed.
    targets : ndarray, shape (N,)
        Values to look up (m).

    Returns
    -------
    ndarray of int64, shape (N,)
        The index numpy's ``argmin(abs(sorted_values - t))`` returns, for each ``t``.
    """
    v = np.asarray(sorted_values, dtype=np.float64)
    t = np.asarray(targets, dtype=np.float64)
    n = v.shape[0]
    hi = np.clip(np.searchsorted(v, t, side="left"), 0, n - 1)  # first value >= t (or the last)
    lo = np.clip(hi - 1, 0, n - 1)  # largest value < t (or the first)
    # |v - t| is monotone on each side of t, so the minimum sits at one of the two neighbours.
    pick_lo = np.abs(v[lo] - t) <= np.abs(v[hi] - t)  # "<=": argmin keeps the earlier index on ties
    best = np.where(pick_lo, lo, hi)
    # argmin returns the first occurrence of the minimal value: step back over repeats.
    return np.searchsorted(v, v[best], side="left").astype(np.int64)


def first_decision_index(odometer_m: np.ndarray, history_m: float = 1.5, start_m: float = 10.0) -> int:
    """First query frame at which HoQ makes a decision (docs/paper.md §6.3).

    The authors' code starts at ``argmin|ω − (history + max(start − history, 0))| + 1``: the first frame *after* the
    one nearest ``max(start_m, history_m)`` metres of odometry, so the first ≈10 m of each traverse are skipped.

    Parameters
    ----------
    odometer_m : ndarray, shape (N,)
        Cumulative wheel-odometry path length ω, metres, non-decreasing.
    history_m, start_m : float
        History length and start offset, metres.

    Returns
    -------
    int
        An index in ``[1, N]``; ``N`` means no frame is decided.
    """
    w = _as_1d("odometer_m", odometer_m, float)
    history_m = _check_positive("history_m", history_m)
    start_m = _check_positive("start_m", start_m, allow_zero=True)
    if w.size == 0:
        return 0
    offset = max(start_m - history_m, 0.0)
    return int(np.argmin(np.abs(w - (history_m + offset)))) + 1


def hoq_windows(odometer_m: np.ndarray, history_m: float = 1.5) -> np.ndarray:
    """Start index of the HoQ history window of every frame (docs/paper.md §6.4); the window is ``s[j]..j`` inclusive.

    As in the authors' code: ``s = argmin|ω − (ω_j − history)|`` (first index on ties), then ``s`` is decremented
    while ``ω_j − ω_s < history``, so the window always spans at least ``history_m`` of odometry. Where fewer than
    ``history_m`` metres lie behind frame ``j`` the window is clamped to start at frame 0 (the reference code never
    reaches that case, because it only decides after ≈10 m).

    Parameters
    ----------
    odometer_m : ndarray, shape (N,)
        Cumulative wheel-odometry path length ω, metres, non-decreasing.
    history_m : float
        History length, metres (> 0).

    Returns
    -------
    ndarray of int64, shape (N,)
        Window start per frame, non-decreasing, ``0 <= s[j] <= j``.
    """
    w = _as_1d("odometer_m", odometer_m, float)
    _check_monotone("odometer_m", w)
    history_m = _check_positive("history_m", history_m)
    n = w.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    s0 = nearest_value_index(w, w - history_m)
    # k[j] = number of frames s with ω_j − ω_s >= history, computed with the same float subtraction as the loop.
    # ω_j − ω_s is non-increasing in s, so those frames form a prefix; searchsorted gives a guess, fixed up exactly.
    k = np.searchsorted(w, w - history_m, side="right").astype(np.int64)
    for _ in range(64):
        # step right over values that still satisfy the condition, left over those that do not
        up = (k < n) & (w - w[np.minimum(k, n - 1)] >= history_m)
        down = (k > 0) & (w - w[np.maximum(k - 1, 0)] < history_m)
        if not (up.any() or down.any()):
            break
        k = np.where(up, np.searchsorted(w, w[np.minimum(k, n - 1)], side="right"), k)
        k = np.where(down, np.searchsorted(w, w[np.maximum(k - 1, 0)], side="left"), k)
    # the decrement loop stops at s0 if it already satisfies the condition, else at the last frame that does
    s = np.minimum(s0, k - 1)
    return np.maximum(s, 0)


def _range_argmin(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """First index of the minimum of ``values[lo[i]:hi[i] + 1]`` for every i (sparse table, O(N log N))."""
    n = values.shape[0]

    def better(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        va, vb = values[a], values[b]
        return np.where((va < vb) | ((va == vb) & (a <= b)), a, b)

    table = [np.arange(n, dtype=np.int64)]
    span = 1
    while 2 * span <= n:
        prev = table[-1]
        table.append(better(prev[: n - 2 * span + 1], prev[span : n - span + 1]))
        span *= 2
    length = hi - lo + 1
    level = np.floor(np.log2(np.maximum(length, 1))).astype(np.int64)
    # guard against log2 rounding at exact powers of two
    level = np.where((1 << (level + 1)) <= length, level + 1, level)
    level = np.where((1 << level) > length, level - 1, level)
    out = np.empty(lo.shape[0], dtype=np.int64)
    for lv in np.unique(level):
        sel = level == lv
        t = table[lv]
        out[sel] = better(t[lo[sel]], t[hi[sel] - (1 << lv) + 1])
    return out


def hoq_best_in_window(
    match_distance: np.ndarray, accepted: np.ndarray, window_start: np.ndarray, frames: np.ndarray
) -> np.ndarray:
    """Best accepted query of each window (docs/paper.md §6.6): ``argmin`` of the distance with rejected frames at +inf.

    Parameters
    ----------
    match_distance : ndarray, shape (N,)
        Best-match descriptor distance per query.
    accepted : ndarray of bool, shape (N,)
        Gate verdict per query.
    window_start : ndarray of int, shape (N,)
        Window start per frame, from :func:`hoq_windows`.
    frames : ndarray of int, shape (M,)
        The decision frames ``j`` (windows ``window_start[j]..j`` inclusive).

    Returns
    -------
    ndarray of int64, shape (M,)
        Query index ``b`` of the best accepted match (first on equal distances), -1 where nothing was accepted.
    """
    d = np.where(accepted, match_distance, np.inf)
    if frames.size == 0:
        return np.zeros(0, dtype=np.int64)
    b = _range_argmin(d, window_start[frames], frames)
    return np.where(np.isfinite(d[b]), b, -1)


# ---------------------------------------------------------------------------------------------------------------------
# the reference localizer
# ---------------------------------------------------------------------------------------------------------------------
def _check_inputs(
    odometer_m: np.ndarray,
    match_index: np.ndarray,
    match_distance: np.ndarray,
    accepted: np.ndarray,
    ref_arclength_m: np.ndarray,
    history_m: float,
    start_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    w = _as_1d("odometer_m", odometer_m, float)
    n = w.shape[0]
    m = _as_1d("match_index", match_index, int, n)
    d = _as_1d("match_distance", match_distance, float, n)
    a = _as_1d("accepted", accepted, bool, n)
    s_ref = _as_1d("ref_arclength_m", ref_arclength_m, float)
    _check_monotone("odometer_m", w)
    _check_monotone("ref_arclength_m", s_ref)
    if s_ref.size == 0:
        raise VprfuseError("hoq: argument 'ref_arclength_m' is empty; the reference needs at least one frame")
    if n and (m.min() < 0 or m.max() >= s_ref.shape[0]):
        raise VprfuseError(f"hoq: argument 'match_index' must lie in [0, {s_ref.shape[0]}) (reference frames)")
    return (
        w,
        m,
        d,
        a,
        s_ref,
        _check_positive("history_m", history_m),
        _check_positive("start_m", start_m, allow_zero=True),
    )


def hoq_reference(
    odometer_m: np.ndarray,
    match_index: np.ndarray,
    match_distance: np.ndarray,
    accepted: np.ndarray,
    ref_arclength_m: np.ndarray,
    history_m: float = 1.5,
    start_m: float = 10.0,
) -> np.ndarray:
    """Estimated reference index of every query frame by History-of-Queries, as the authors' code computes it.

    For each decision frame ``j >= first_decision_index(ω, history_m, start_m)``:

    1. window ``s..j`` inclusive from :func:`hoq_windows`;
    2. ``b`` = the accepted query of the window with the smallest ``match_distance`` (first on ties); none → -1;
    3. ``Δ = |ω_j − ω_b|``; estimate = ``argmin_r |s_ref[r] − (s_ref[m_b] + Δ)|`` over **all** reference frames
       (first on ties, no wrap-around past the end of the reference).

    Differences from the paper's text (the code is followed): the paper projects along the reference from the best
    match forwards only (``q = b + argmin|Δ − S| − 1``), the code searches the nearest arc length over the whole
    reference — equal except where the reference arc length repeats (a stationary reference). Rejected matches get
    +inf rather than ``1 + max D`` (same decision). The code's "other way round the loop" comparison with
    ``loop_gap = 0`` never changes a 1.5 m window and is left out.

    Parameters
    ----------
    odometer_m : ndarray, shape (N,)
        Cumulative wheel-odometry path length ω of the query, metres, non-decreasing.
    match_index : ndarray of int, shape (N,)
        Best-matching reference index per query.
    match_distance : ndarray, shape (N,)
        Descriptor distance of that match (smaller = better).
    accepted : ndarray of bool, shape (N,)
        Gate verdict per query (all True = the unverified VPR baseline).
    ref_arclength_m : ndarray, shape (n_ref,)
        Cumulative ground-truth arc length of the reference, metres, non-decreasing.
    history_m : float
        History length, metres (paper 1.5).
    start_m : float
        Odometry skipped before the first decision, metres (code: 10; the window needs ``history_m`` anyway).

    Returns
    -------
    ndarray of int64, shape (N,)
        Estimated reference index, -1 where there is no estimate (before the first decision frame, or nothing
        accepted in the window).
    """
    w, m, d, a, s_ref, history_m, start_m = _check_inputs(
        odometer_m, match_index, match_distance, accepted, ref_arclength_m, history_m, start_m
    )
    n = w.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    j0 = first_decision_index(w, history_m, start_m) if n else 0
    frames = np.arange(j0, n, dtype=np.int64)
    if frames.size == 0:
        return out
    starts = hoq_windows(w, history_m)
    b = hoq_best_in_window(d, a, starts, frames)
    ok = b >= 0
    jj, bb = frames[ok], b[ok]
    delta = np.abs(w[jj] - w[bb])
    out[jj] = nearest_value_index(s_ref, s_ref[m[bb]] + delta)
    return out


def hoq_reference_loop(
    odometer_m: np.ndarray,
    match_index: np.ndarray,
    match_distance: np.ndarray,
    accepted: np.ndarray,
    ref_arclength_m: np.ndarray,
    history_m: float = 1.5,
    start_m: float = 10.0,
) -> np.ndarray:
    """Frame-by-frame loop version of :func:`hoq_reference`: slow, literal, for tests and benchmarks.

    Same parameters and result as :func:`hoq_reference`; written as plainly as the algorithm reads (a ``while`` loop
    for the window, ``np.argmin`` for every search).
    """
    w, m, d, a, s_ref, history_m, start_m = _check_inputs(
        odometer_m, match_index, match_distance, accepted, ref_arclength_m, history_m, start_m
    )
    n = w.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return out
    j0 = int(np.argmin(np.abs(w - (history_m + max(start_m - history_m, 0.0))))) + 1
    for j in range(j0, n):
        s = int(np.argmin(np.abs(w - (w[j] - history_m))))
        while s > 0 and w[j] - w[s] < history_m:
            s -= 1
        window = np.arange(s, j + 1)
        dist = np.where(a[window], d[window], np.inf)
        k = int(np.argmin(dist))
        if not np.isfinite(dist[k]):
            continue
        b = int(window[k])
        delta = abs(w[j] - w[b])
        out[j] = int(np.argmin(np.abs(s_ref - (s_ref[m[b]] + delta))))
    return out


def localize_hoq_reference(
    obs: VPRObservations, gate: str = "monitor", history_m: float = 1.5, start_m: float = 10.0
) -> Estimate:
    """HoQ as a localizer: the reference pose of the estimated reference index for every frame.

    Parameters
    ----------
    obs : VPRObservations
        Matches, verdicts, query odometry and reference poses.
    gate : str
        Which verdicts to trust (``"vpr"`` = accept all, ``"monitor"``, ``"svm"``, ``"np"``, ``"nr"``, ``"oracle"``).
    history_m, start_m : float
        See :func:`hoq_reference`.

    Returns
    -------
    Estimate
        ``xyyaw`` shape (N, 3) = ``obs.ref_xyyaw[ref_index]`` (NaN where not localized), ``ref_index`` (-1 = none),
        ``policy = "hoq-" + gate``, ``mode = "reference"``; ``info`` holds the gate and parameters.
    """
    accepted = obs.gate(gate)
    ref_index = hoq_reference(
        obs.odometer_m, obs.match_index, obs.match_distance, accepted, obs.ref_arclength_m, history_m, start_m
    )
    localized = ref_index >= 0
    xyyaw = np.full((len(obs), 3), np.nan)
    xyyaw[localized] = obs.ref_xyyaw[ref_index[localized]]
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=xyyaw,
        localized=localized,
        ref_index=ref_index,
        policy=f"hoq-{gate}",
        mode="reference",
        info={"gate": gate, "history_m": float(history_m), "start_m": float(start_m), "n_fixes": int(accepted.sum())},
    )
