"""The 48 statistical features of one vector and the 192-d integrity-monitor input built from them.

The monitor of Claxton et al. (RA-L 2024) describes each VPR match by 48 statistics of each of four vectors: the
distances ``D`` from the query to every reference, the best-match reference descriptor ``R``, the query descriptor
``Q`` and their difference ``V = R - Q``. This module implements the authors' code (pyaarapsi v0.4.0,
``nn_factors.make_components``), not the feature list of their ``Statistical_Features.md`` or the paper text, where
the two differ; :func:`statistical_features` lists every difference (``docs/paper.md``
§1).

Everything is vectorised over leading batch dimensions: one call handles any number of vectors of the same length
with one sort per vector, reused for the percentiles, the smallest and largest values and the median.

One module, just over 500 lines: the authors' feature code in their order, which a split would scatter.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vprfuse.errors import DataError

__all__ = [
    "LAYOUTS",
    "N_FEATURES",
    "distance_features",
    "monitor_features",
    "statistical_features",
    "svm_factors",
]

N_FEATURES = 48
"""Number of statistics per vector."""

LAYOUTS: dict[str, int] = {
    "192": 192,
    "48": 48,
    "svm": 2,
    "distance": 1,
    "odo": 6,
    "48+odo": 54,
    "scores": 5,
    "scores+odo": 17,
}
"""Feature layouts monitors consume, with their widths.

``"192"``: :func:`monitor_features` (blocks D, R, Q, V); ``"48"``: :func:`distance_features` (the D block alone);
``"svm"``: :func:`svm_factors` (grad, va); ``"distance"``: the best-match distance alone (threshold monitors).
Not in the paper: ``"odo"``, the odometry consistency of the match with earlier matches
(:func:`vprfuse.integrity.consistency.odometry_consistency`), and ``"48+odo"``, the D block followed by it. These
two need the query's odometry and the reference poses, so :func:`vprfuse.integrity.matching.match` leaves them to
:func:`vprfuse.integrity.consistency.add_sequence_layouts`. ``"scores"`` and ``"scores+odo"``: the layouts of a
matched log, which has candidates' scores but no descriptors (:mod:`vprfuse.integrity.log_features`).
"""

# Percentile fractions 0, 0.05, ..., 1 (numpy divides the percentages by 100 the same way).
_PCT = np.arange(0, 101, 5) / 100.0
_I_P25, _I_P50, _I_P75 = 5, 10, 15
# Rows per internal block: keeps the temporaries of one block near the L2 cache size, whatever the batch size.
_BLOCK_ELEMENTS = 1 << 17
# Half-width of the window around the minimum whose median is feature 45 (x[k-10 : k+10], end-exclusive).
_EPS_HALF_WINDOW = 10
# Stride of the coarse search of count(x < eps) on the sorted rows (the fine search reads this many values).
_COUNT_STEP = 64


def statistical_features(x: np.ndarray) -> np.ndarray:
    """The 48 statistics of each vector along the last axis, as the authors' code computes them.

    Positions below are 1-based as in ``Statistical_Features.md``; the returned column is position - 1. ``R`` is
    the range ``max(x) - min(x)``, ``P_p`` the numpy linear-interpolated percentile, ``s`` the vector sorted
    ascending, ``k`` the first index of the minimum. Local minima are indices ``i`` with ``x[i] < x[i-1]`` and
    ``x[i] < x[i+1]`` (strict; plateaus are not minima), plus index 0 when ``x[1] > x[0]`` and index ``n-1`` when
    ``x[n-1] < x[n-2]``.

    ====== =================================================================================================
    pos    statistic (where the authors' code differs from their feature list, the code is followed)
    ====== =================================================================================================
    1      mean / R
    2      population std / R
    3-23   P_0, P_5, ..., P_100, each / R (linear interpolation, not the list's index rounding)
    24-28  five smallest values ascending / R
    29-33  five largest values, largest first / R
    34     sum / (R n) -- duplicates position 1, as in the code
    35     R / max
    36     (P_75 - P_25) / R / R -- divided by R twice, as in the code (the list says once)
    37     mean / (P_50 R)
    38     (P_75 - P_50) / (P_75 - P_25)
    39     std of the local-minimum values / R -- the code's normaliser (the list swaps 39 and 40)
    40     std of the local-minimum indices (0-based) / n
    41     abs(s_0 - s_1) / R (ties count, so it can be 0)
    42     always 0: the code's "maxima sensitivity" finds the maximum twice
    43     mean over minima i of (abs(x_i - min) / R) (abs(i - k) / n) (absolute index difference, as in the code)
    44     std / (max - min) of those per-minimum products (the list says max - min alone)
    45     abs(eps - min) / R, eps = median of x[max(0, k-10) : min(n, k+10)] (end-exclusive, as in the code)
    46     count(x < eps) / n
    47     gradient at the minimum / R: (x[k-1] - x[k]) + (x[k+1] - x[k]), one-sided at the ends (the list puts
           the VA ratio here and averages the gradient without / R)
    48     VA ratio: (second-smallest - smallest local-minimum value) / R
    ====== =================================================================================================

    Any non-finite result (0/0 or x/0) is set to 0, as pyaarapsi v0.4.0 does. The reference raises on inputs it
    cannot handle; here they get these defined, finite values instead:

    * ``n <= 5``: the five smallest (largest) values repeat the largest (smallest) value once the vector runs out;
      ``n == 1`` has ``s_1 = s_0``, no local minima and gradient 0.
    * fewer than two local minima (e.g. a unimodal or monotone vector): position 48 is 0; with none, positions
      39, 40, 43 and 44 are 0; with one, 39, 40 and 44 are 0 (a spread of one value).
    * a constant vector (``R = 0``): all 48 statistics are 0 (0/0 and x/0 give 0; it has no local minima).
    * ties: ``k`` is the first index of the minimum; equal neighbours are never local minima.

    Precision: the sort, sum, mean, std, median window, comparisons and gradient run in the input's dtype, as the
    reference does (float32 descriptors give float32 statistics); percentiles are interpolated in float64 between
    the sorted values, as ``np.percentile`` does for an array of percentiles; the local-minimum statistics
    accumulate in float64 (a difference of about 1e-7 relative from float32 accumulation).

    Parameters
    ----------
    x : ndarray, shape (..., n)
        Vectors along the last axis, ``n >= 1``, finite. float32 is computed in float32, float64 in float64,
        any other real dtype is converted to float64.

    Returns
    -------
    ndarray, shape (..., 48), float64
        The statistics of each vector.

    Raises
    ------
    DataError
        When ``x`` is not real, has no last axis or an empty one, or holds NaN or inf.
    """
    arr = _as_real_array(x, "x")
    if arr.ndim == 0:
        raise DataError("x: shape (); expected an array of shape (..., n) with n >= 1")
    n = arr.shape[-1]
    if n == 0:
        raise DataError(f"x: shape {arr.shape} has an empty last axis; expected n >= 1 values per vector")
    flat = arr.reshape(-1, n)
    _check_finite(flat, "x")
    return _features_blocks(flat).reshape(*arr.shape[:-1], N_FEATURES)


def distance_features(distances: np.ndarray) -> np.ndarray:
    """The 48 statistics of each query's distance vector (the D block of :func:`monitor_features`).

    Parameters
    ----------
    distances : ndarray, shape (N, n_ref)
        Euclidean descriptor distances from each query to every reference, finite, ``n_ref >= 1``. Computed in
        its dtype (the reference uses float64).

    Returns
    -------
    ndarray, shape (N, 48), float64
        See :func:`statistical_features`.
    """
    dist = _check_matrix(distances, "distances", "n_ref", "reference set")
    return _features_blocks(dist)


def monitor_features(distances: np.ndarray, best_ref_desc: np.ndarray, query_desc: np.ndarray) -> np.ndarray:
    """The 192-d integrity-monitor input of each query: 48 statistics of each of D, R, Q and V = R - Q.

    The blocks are concatenated in the authors' code order **D, R, Q, V** (columns 0-47, 48-95, 96-143,
    144-191); the paper and ``Model_Structure.md`` list D, Q, R, V. Descriptors are used as given (no
    normalisation); for R, Q and V the "sequence" is the descriptor dimension. D is computed in the dtype of
    ``distances`` (float64 in the reference); R, Q and V in the descriptor dtype, as the reference does (float32
    descriptors give float32 statistics, stored as float64), with V = R - Q formed in that dtype (the common
    dtype of the two descriptor arrays).

    Parameters
    ----------
    distances : ndarray, shape (N, n_ref)
        Distances from each query descriptor to every reference descriptor.
    best_ref_desc : ndarray, shape (N, d)
        Descriptor of each query's best-match (minimum-distance) reference.
    query_desc : ndarray, shape (N, d)
        Each query's descriptor.

    Returns
    -------
    ndarray, shape (N, 192), float64

    Raises
    ------
    DataError
        On non-finite values (naming the array and the first bad row), an empty reference set or mismatched
        shapes.
    """
    dist = _check_matrix(distances, "distances", "n_ref", "reference set")
    ref = _check_matrix(best_ref_desc, "best_ref_desc", "d", "descriptor")
    qry = _check_matrix(query_desc, "query_desc", "d", "descriptor")
    if ref.shape != qry.shape:
        raise DataError(
            f"best_ref_desc: shape {ref.shape} differs from query_desc {qry.shape}; expected the same (N, d)"
        )
    if dist.shape[0] != qry.shape[0]:
        raise DataError(
            f"distances: {dist.shape[0]} rows but query_desc has {qry.shape[0]}; expected one row per query"
        )
    common = np.result_type(ref.dtype, qry.dtype)
    return _monitor_features_unchecked(dist, ref.astype(common, copy=False), qry.astype(common, copy=False))


def svm_factors(distances: np.ndarray) -> np.ndarray:
    """The two factors of the SVM baseline (Carson et al. 2022, ``RobotMonitor2D``) of each distance vector.

    Columns, in the reference's alphabetical order:

    * ``grad``: (D[k-1] - D[k]) + (D[k+1] - D[k]) at ``k = argmin D`` (first on ties), one-sided at the ends,
      **not** divided by the range (unlike position 47 of :func:`statistical_features`); 0 when ``n_ref == 1``.
    * ``va``: (second-smallest - smallest local-minimum value) / (max - min), local minima as in
      :func:`statistical_features`; 0 when there are fewer than two local minima or the vector is constant.

    Parameters
    ----------
    distances : ndarray, shape (N, n_ref)
        Raw (un-normalised) distances from each query to every reference.

    Returns
    -------
    ndarray, shape (N, 2), float64
        ``[grad, va]`` per query.
    """
    dist = _check_matrix(distances, "distances", "n_ref", "reference set")
    return _features_and_svm(dist)[1]


# -------------------------------------------------------------------------------------------------------------------
# Internals (inputs already validated: 2-D, C-contiguous, float32/float64, finite, n >= 1).


def _monitor_features_unchecked(dist: np.ndarray, ref: np.ndarray, qry: np.ndarray) -> np.ndarray:
    """:func:`monitor_features` without validation; ``ref`` and ``qry`` share a float dtype."""
    out = np.empty((dist.shape[0], 4 * N_FEATURES))
    if dist.shape[0] == 0:
        return out
    out[:, :N_FEATURES] = _features_blocks(dist)
    out[:, N_FEATURES : 2 * N_FEATURES] = _features_blocks(ref)
    out[:, 2 * N_FEATURES : 3 * N_FEATURES] = _features_blocks(qry)
    out[:, 3 * N_FEATURES :] = _features_blocks(np.subtract(ref, qry))
    return out


def _block_rows(n: int) -> int:
    return max(1, _BLOCK_ELEMENTS // n)


def _features_blocks(x: np.ndarray) -> np.ndarray:
    """The [B, 48] statistics of the rows of ``x`` [B, n], block by block (each block fully vectorised)."""
    return _features_and_svm(x)[0]


def _features_and_svm(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The [B, 48] statistics and the [B, 2] SVM factors of the rows of ``x`` [B, n], from the same pass."""
    out = np.empty((x.shape[0], N_FEATURES))
    factors = np.empty((x.shape[0], 2))
    # Blocks of equal size: a short last block would cost nearly as much as a full one (per-call overheads).
    n_blocks = -(-x.shape[0] // _block_rows(x.shape[1]))
    step = max(1, -(-x.shape[0] // max(n_blocks, 1)))
    for start in range(0, x.shape[0], step):
        block = slice(start, start + step)
        out[block] = _features48(x[block], factors[block])
    return out, factors


def _features48(x: np.ndarray, svm_out: np.ndarray | None = None) -> np.ndarray:
    """The 48 statistics of each row of ``x`` [B, n] (see :func:`statistical_features`).

    ``svm_out`` [B, 2], when given, receives the SVM factors (raw gradient, VA ratio) from the same pass.
    """
    b, n = x.shape
    rows = np.arange(b)
    s = np.sort(x, axis=1)

    # Percentiles by numpy's linear rule on the one sort: (n-1) p / 100 interpolated, numpy's lerp form.
    virtual = (n - 1) * _PCT
    lo = np.floor(virtual).astype(np.intp)
    hi = np.minimum(lo + 1, n - 1)
    gamma = virtual - lo
    lower = s[:, lo].astype(np.float64)
    upper = s[:, hi]
    diff = upper - lower
    pct = np.where(gamma >= 0.5, upper - diff * (1.0 - gamma), lower + diff * gamma)
    x_max = pct[:, 20]
    value_range = x_max - pct[:, 0]

    total = x.sum(axis=1)
    mean = total / n  # stays in the input dtype, as np.mean does
    centred = x - mean[:, None]
    np.square(centred, out=centred)
    std = np.sqrt(centred.sum(axis=1) / n)
    del centred

    k = np.argmin(x, axis=1)
    minima = _minima(x, pct[:, 0], k)
    eps = _window_median(x, rows, k)
    grad = _gradient_at_min(x, rows, k)
    below_eps = _count_below(s, eps)

    # Numerators of the statistics divided by R, then one division; the others are overwritten after it.
    first = np.arange(5)
    num = np.empty((b, N_FEATURES))
    num[:, 0] = mean
    num[:, 1] = std
    num[:, 2:23] = pct
    num[:, 23:28] = s[:, np.minimum(first, n - 1)]
    num[:, 28:33] = s[:, np.maximum(n - 1 - first, 0)]
    num[:, 33] = total.astype(np.float64) / n
    num[:, 38] = minima.std_values
    num[:, 40] = np.abs(s[:, 0] - s[:, min(1, n - 1)])
    num[:, 42] = minima.mean_weighted / n
    num[:, 44] = np.abs(eps - s[:, 0])
    num[:, 46] = grad
    num[:, 47] = minima.va_gap
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        iqr = pct[:, _I_P75] - pct[:, _I_P25]
        num[:, 35] = iqr / value_range
        num[:, 36] = mean.astype(np.float64) / pct[:, _I_P50]
        out = np.divide(num, value_range[:, None], out=num)
        out[:, 34] = value_range / x_max
        out[:, 37] = (pct[:, _I_P75] - pct[:, _I_P50]) / iqr
    out[:, 39] = minima.std_index / n
    out[:, 41] = 0.0
    out[:, 43] = minima.rel_std_weighted
    out[:, 45] = below_eps / n
    out[~np.isfinite(out)] = 0.0
    if svm_out is not None:
        svm_out[:, 0] = grad
        svm_out[:, 1] = out[:, 47]
    return out


def _local_minima_mask(x: np.ndarray) -> np.ndarray:
    """Boolean [B, n]: strict local minima, the ends counting when they are below their one neighbour."""
    b, n = x.shape
    mask = np.empty((b, n), dtype=bool)
    if n < 2:
        mask[:] = False
        return mask
    below_left = x[:, 1:] < x[:, :-1]  # x[i] < x[i-1], i = 1..n-1
    below_right = x[:, :-1] < x[:, 1:]  # x[i] < x[i+1], i = 0..n-2
    np.logical_and(below_left[:, :-1], below_right[:, 1:], out=mask[:, 1:-1])
    mask[:, 0] = below_right[:, 0]
    mask[:, -1] = below_left[:, -1]
    return mask


class _Minima(NamedTuple):
    """Local-minimum statistics per row (float64, 0 where a row has too few minima)."""

    std_values: np.ndarray  # std of the minima values
    std_index: np.ndarray  # std of the minima indices
    mean_weighted: np.ndarray  # mean of (x_i - min) |i - k| over the minima (pos 43 before / (R n))
    rel_std_weighted: np.ndarray  # std / (max - min) of those products (pos 44; scale-free)
    va_gap: np.ndarray  # second-smallest minus smallest minimum value (pos 48 before / R)
    n_minima: np.ndarray  # number of minima (not 'count', which would hide tuple.count)


def _minima(x: np.ndarray, x_min: np.ndarray, k: np.ndarray) -> _Minima:
    """Statistics of the local minima of each row of ``x`` [B, n], on the compacted minima (about n/3 per row).

    Standard deviations of values are two-pass (about the segment mean), as ``np.std`` computes them, so nearly
    equal minima keep their tiny spreads; that of the indices comes from exact integer sums. Position 44 is a
    ratio of spreads, so the per-row factor 1/(R n) of its products cancels and is left out.
    """
    b, n = x.shape
    mask = _local_minima_mask(x)
    flat = np.flatnonzero(mask)
    # Rows are contiguous in ``flat``: their bounds come from a search, not another pass over the mask.
    bounds = np.searchsorted(flat, np.arange(b + 1) * n)
    count = np.diff(bounds)
    zeros = np.zeros(b)
    if flat.size == 0:
        return _Minima(zeros, zeros, zeros, zeros, zeros, count)
    has = count > 0
    every = bool(has.all())  # the usual case: no scatter of the segment results
    # reduceat over the non-empty rows only: their starts increase strictly, so each segment ends at the next.
    starts = bounds[:-1] if every else bounds[:-1][has]
    safe_count = np.maximum(count, 1)

    def seg(reduce: np.ufunc, v: np.ndarray) -> np.ndarray:
        if every:
            return reduce.reduceat(v, starts)
        out = np.zeros(b, dtype=v.dtype)
        out[has] = reduce.reduceat(v, starts)
        return out

    def seg_std(v: np.ndarray, mean: np.ndarray) -> np.ndarray:
        dev = np.repeat(mean, count)
        np.subtract(v, dev, out=dev)
        np.square(dev, out=dev)
        return np.sqrt(seg(np.add, dev) / safe_count)

    flat_k = k + np.arange(0, b * n, n)
    offset = np.repeat(flat_k, count)
    np.subtract(flat, offset, out=offset)  # i - k: the std of i is that of i - k
    if n <= 1 << 15:  # count * sum(offset^2) < 2^63: the variance times count^2 is an exact integer
        s1 = seg(np.add, offset)
        s2 = seg(np.add, np.square(offset))
        std_index = np.sqrt((count * s2 - s1 * s1).astype(np.float64)) / safe_count
    else:
        std_index = seg_std(offset.astype(np.float64), seg(np.add, offset) / safe_count)
    u = np.take(x.ravel(), flat).astype(np.float64, copy=False)
    u -= np.repeat(x_min, count)  # x_i - min >= 0, in float64
    std_values = seg_std(u, seg(np.add, u) / safe_count)
    weighted = np.abs(offset, out=offset).astype(np.float64)
    weighted *= u
    mean_weighted = seg(np.add, weighted) / safe_count
    spread = seg(np.maximum, weighted) - seg(np.minimum, weighted)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_std = np.where(has, seg_std(weighted, mean_weighted) / spread, 0.0)

    # Two smallest minima. k (the first argmin) is a local minimum unless x[k+1] ties with it; then the
    # smallest minimum is the global one (u = 0) and the second is the smallest of the others.
    k_is_min = mask[np.arange(b), k]
    enough = count >= 2
    u[np.searchsorted(flat, flat_k[k_is_min])] = np.inf
    gap = np.where(enough & k_is_min, seg(np.minimum, u), 0.0)
    other = np.flatnonzero(enough & ~k_is_min)
    if other.size:
        inf = np.array(np.inf, dtype=x.dtype)
        two = np.partition(np.where(mask[other], x[other], inf), 1, axis=1)
        gap[other] = two[:, 1].astype(np.float64) - two[:, 0]
    return _Minima(std_values, std_index, mean_weighted, rel_std, gap, count)


def _window_median(x: np.ndarray, rows: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Median of x[max(0, k-10) : min(n, k+10)] per row, in the input dtype (np.median's rule)."""
    n = x.shape[1]
    start = np.maximum(k - _EPS_HALF_WINDOW, 0)
    stop = np.minimum(k + _EPS_HALF_WINDOW, n)
    length = stop - start
    cols = start[:, None] + np.arange(2 * _EPS_HALF_WINDOW)
    window = x[rows[:, None], np.minimum(cols, n - 1)]
    window[cols >= stop[:, None]] = np.inf
    window.sort(axis=1)
    low = window[rows, (length - 1) // 2]
    high = window[rows, length // 2]
    with np.errstate(over="ignore"):
        even = (low + high) / 2
    return np.where(length % 2 == 1, low, even).astype(x.dtype, copy=False)


def _count_below(s: np.ndarray, value: np.ndarray) -> np.ndarray:
    """count(s[i] < value[i]) per row of the row-sorted ``s`` [B, n]: a coarse then a fine search, exact."""
    b, n = s.shape
    step = _COUNT_STEP
    if n <= 2 * step:
        return np.count_nonzero(s < value[:, None], axis=1)
    # s[:, step - 1 :: step] is sorted too: c of its entries below the value mean s[: c * step] all are.
    coarse = np.count_nonzero(s[:, step - 1 :: step] < value[:, None], axis=1) * step
    cols = coarse[:, None] + np.arange(step)
    inside = cols < n
    window = s[np.arange(b)[:, None], np.minimum(cols, n - 1)]
    return coarse + np.count_nonzero((window < value[:, None]) & inside, axis=1)


def _gradient_at_min(x: np.ndarray, rows: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(x[k-1] - x[k]) + (x[k+1] - x[k]) per row, one-sided at the ends, 0 for n == 1; float64."""
    n = x.shape[1]
    centre = x[rows, k]
    left = x[rows, np.maximum(k - 1, 0)] - centre
    right = x[rows, np.minimum(k + 1, n - 1)] - centre
    grad = np.where(k == 0, right, np.where(k == n - 1, left, left + right))
    return grad.astype(np.float64)


# -------------------------------------------------------------------------------------------------------------------
# Validation.


def _as_real_array(values: object, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype.kind not in "fiub":
        raise DataError(f"{name}: dtype {arr.dtype}; expected real numbers (float32 or float64)")
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    return np.ascontiguousarray(arr) if arr.ndim else arr


def _check_finite(arr2d: np.ndarray, name: str) -> None:
    """Raise naming the first row of ``arr2d`` [B, n] that holds NaN or inf."""
    # A finite sum proves every value finite (NaN and inf propagate) without a boolean copy of the array; only
    # a non-finite sum (bad values, or finite ones overflowing) needs the element-wise test.
    with np.errstate(over="ignore", invalid="ignore"):
        if arr2d.size == 0 or np.isfinite(np.add.reduce(arr2d, axis=None)):
            return
    if not np.isfinite(arr2d).all():
        row = int(np.flatnonzero(~np.isfinite(arr2d).all(axis=1))[0])
        raise DataError(f"{name}: row {row} contains NaN or inf; expected finite values")


def _check_matrix(values: object, name: str, width_name: str, what: str) -> np.ndarray:
    """A finite 2-D float32/float64 array with at least one column."""
    arr = _as_real_array(values, name)
    if arr.ndim != 2:
        raise DataError(f"{name}: shape {arr.shape}; expected a 2-D array (N, {width_name})")
    if arr.shape[1] == 0:
        raise DataError(f"{name}: shape {arr.shape} has an empty {what}; expected {width_name} >= 1")
    _check_finite(arr, name)
    return arr
