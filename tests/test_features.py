"""Tests of vprfuse.integrity.features: the reference worked examples, an independent per-vector oracle, degenerate
inputs, batching and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vprfuse.errors import VprfuseError
from vprfuse.integrity.features import (
    LAYOUTS,
    _check_finite,
    _count_below,
    _local_minima_mask,
    distance_features,
    monitor_features,
    statistical_features,
    svm_factors,
)

TOL = 1e-9


def oracle48(x: np.ndarray) -> np.ndarray:
    """The 48 features of one vector written the obvious way (docs/paper.md §1.3/§1.4), one vector at a time.

    Degenerate cases follow the conventions documented in statistical_features (the reference raises there).
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    p = np.percentile(x, np.arange(0, 101, 5))
    r = p[20] - p[0]
    s = np.sort(x)
    k = int(np.argmin(x))
    minima = []
    for i in range(n):
        left = i == 0 or x[i] < x[i - 1]
        right = i == n - 1 or x[i] < x[i + 1]
        if n > 1 and left and right:
            minima.append(i)
    mv = x[minima]
    mi = np.array(minima, dtype=np.float64)
    f = np.zeros(48)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        f[0] = np.mean(x) / r
        f[1] = np.std(x) / r
        f[2:23] = p / r
        f[23:28] = [s[min(j, n - 1)] / r for j in range(5)]
        f[28:33] = [s[max(n - 1 - j, 0)] / r for j in range(5)]
        f[33] = np.sum(x) / (r * n)
        f[34] = r / p[20]
        f[35] = (p[15] - p[5]) / r / r
        f[36] = np.mean(x) / p[10] / r
        f[37] = (p[15] - p[10]) / (p[15] - p[5])
        if minima:
            f[38] = np.std(mv) / r
            f[39] = np.std(mi) / n
            v = (np.abs(mv - x[k]) / r) * (np.abs(mi - k) / n)
            f[42] = np.mean(v)
            f[43] = np.std(v) / (v.max() - v.min())
        f[40] = abs(s[0] - s[min(1, n - 1)]) / r
        eps = np.median(x[max(0, k - 10) : min(n, k + 10)])
        f[44] = abs(eps - x[k]) / r
        f[45] = np.sum(x < eps) / n
        if n == 1:
            grad = 0.0
        elif k == 0:
            grad = x[1] - x[0]
        elif k == n - 1:
            grad = x[n - 2] - x[n - 1]
        else:
            grad = (x[k - 1] - x[k]) + (x[k + 1] - x[k])
        f[46] = grad / r
        if len(minima) >= 2:
            lowest = np.sort(mv)
            f[47] = (lowest[1] - lowest[0]) / r
    f[~np.isfinite(f)] = 0.0
    return f


# ---------------------------------------------------------------------------------------------------------------
# Reference worked examples (docs/paper.md §1.6).


def test_toy12_reproduces_reference(reference_examples: dict) -> None:
    ex = reference_examples["toy12"]
    x = np.array(ex["x"])
    np.testing.assert_allclose(statistical_features(x), ex["features48"], rtol=0, atol=TOL)
    mask = _local_minima_mask(x[None])[0]
    np.testing.assert_array_equal(np.flatnonzero(mask), ex["local_minima_indices_0based"])
    np.testing.assert_allclose(x[mask], ex["local_minima_values"], rtol=0, atol=0)


def test_window40_reproduces_reference_end_exclusive_window(reference_examples: dict) -> None:
    ex = reference_examples["window40"]
    f = statistical_features(np.array(ex["x"]))
    np.testing.assert_allclose(f, ex["features48"], rtol=0, atol=TOL)
    assert f[44] == pytest.approx(0.28823529, abs=1e-8)  # x[10:30]; an inclusive window gives 0.29411765
    assert f[45] == pytest.approx(0.25)


def _example192_inputs(ex: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    refs = np.array(ex["ref_feats"])
    query = np.array(ex["qry_feat"])
    dist = np.array(ex["distance_vector"])
    return dist[None], refs[ex["match_index_0based"]][None], query[None]


def test_example192_reproduces_reference_in_block_order_drqv(reference_examples: dict) -> None:
    ex = reference_examples["example192"]
    dist, best, query = _example192_inputs(ex)
    f = monitor_features(dist, best, query)
    assert f.shape == (1, 192) and f.dtype == np.float64
    np.testing.assert_allclose(f[0], ex["features192"], rtol=0, atol=TOL)
    # Block order D, R, Q, V: each block is the 48 statistics of its vector.
    blocks = [dist[0], best[0], query[0], best[0] - query[0]]
    for i, vec in enumerate(blocks):
        np.testing.assert_allclose(f[0, 48 * i : 48 * (i + 1)], statistical_features(vec), rtol=0, atol=0)
    np.testing.assert_array_equal(distance_features(dist), f[:, :48])


def test_example192_float32_descriptors_computed_in_float32(reference_examples: dict) -> None:
    """R, Q, V statistics use the descriptor dtype; expect ~1e-7 relative deviations (the JSON dtype_note)."""
    ex = reference_examples["example192"]
    assert "float64" in ex["dtype_note"]
    dist, best, query = _example192_inputs(ex)
    f32 = monitor_features(dist, best.astype(np.float32), query.astype(np.float32))[0]
    expected = np.array(ex["features192"])
    np.testing.assert_allclose(f32[:48], expected[:48], rtol=0, atol=TOL)  # D stays float64
    np.testing.assert_allclose(f32[48:], expected[48:], rtol=2e-5, atol=2e-6)
    # V is formed in float32, as the reference does: its statistics match a float32 subtraction exactly.
    v32 = best.astype(np.float32) - query.astype(np.float32)
    np.testing.assert_array_equal(f32[144:], statistical_features(v32[0]))


def test_svm_factors_are_grad_and_va_of_spec_section4(reference_examples: dict) -> None:
    d = np.array(reference_examples["example192"]["distance_vector"])
    grad, va = svm_factors(d[None])[0]
    # argmin k = 3: (D[2] - D[3]) + (D[4] - D[3]), not divided by the range.
    assert grad == pytest.approx((d[2] - d[3]) + (d[4] - d[3]), abs=1e-12)
    minima_values = np.sort(d[[1, 3, 5, 9]])
    assert va == pytest.approx((minima_values[1] - minima_values[0]) / (d.max() - d.min()), abs=1e-12)
    f = statistical_features(d)
    assert grad == pytest.approx(f[46] * (d.max() - d.min()), rel=1e-12)
    assert va == f[47]


def test_layouts_contract() -> None:
    # the paper's layouts, unchanged, plus vprfuse's odometry-consistency and matched-log (score-only) layouts
    assert LAYOUTS == {
        "192": 192,
        "48": 48,
        "svm": 2,
        "distance": 1,
        "odo": 6,
        "48+odo": 54,
        "scores": 5,
        "scores+odo": 17,
    }


# ---------------------------------------------------------------------------------------------------------------
# Oracle agreement, batching, degenerate inputs.


def test_matches_oracle_on_random_vectors_and_batched_equals_row_by_row() -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate(
        [
            rng.random((20, 300)) * 2.0,  # distance-like
            rng.standard_normal((20, 300)) * 0.02,  # descriptor-like, signed, median near 0
            rng.integers(0, 4, size=(20, 300)).astype(float),  # heavy ties and plateaus
        ]
    )
    batched = statistical_features(x.reshape(3, 20, 300))
    assert batched.shape == (3, 20, 48)
    batched = batched.reshape(60, 48)
    rows = np.stack([statistical_features(row) for row in x])
    np.testing.assert_allclose(batched, rows, rtol=1e-13, atol=1e-13)
    oracle = np.stack([oracle48(row) for row in x])
    np.testing.assert_allclose(batched, oracle, rtol=1e-9, atol=1e-9)


def test_large_batch_spans_several_internal_blocks() -> None:
    rng = np.random.default_rng(4)
    x = rng.random((700, 1000))  # more rows than one internal block holds
    batched = statistical_features(x)
    picks = [0, 130, 131, 699]
    np.testing.assert_allclose(batched[picks], [oracle48(x[i]) for i in picks], rtol=1e-9, atol=1e-9)


vector_values = st.one_of(
    st.integers(-3, 3).map(float),  # ties, constant runs
    # magnitudes below 1e-100 next to O(1) values only measure the two implementations' rounding (a 1e-158
    # entry moved feature 43 by 8e-9 relative), not the features
    st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, allow_subnormal=False).filter(
        lambda v: v == 0.0 or abs(v) > 1e-100
    ),
)


@settings(deadline=None, max_examples=150)
@given(hnp.arrays(np.float64, st.integers(1, 40), elements=vector_values))
def test_property_finite_shape48_and_agrees_with_oracle(x: np.ndarray) -> None:
    f = statistical_features(x)
    assert f.shape == (48,) and f.dtype == np.float64
    assert np.isfinite(f).all()
    assert f[41] == 0.0
    assert 0.0 <= f[45] <= 1.0
    np.testing.assert_allclose(f, oracle48(x), rtol=1e-9, atol=1e-9)


@settings(deadline=None, max_examples=60)
@given(hnp.arrays(np.float32, st.tuples(st.integers(1, 4), st.integers(1, 8)), elements=st.integers(-2, 2).map(float)))
def test_property_small_float32_batches_with_ties_stay_finite(x: np.ndarray) -> None:
    f = statistical_features(x)
    assert f.shape == (x.shape[0], 48)
    assert np.isfinite(f).all()
    np.testing.assert_allclose(f, np.stack([oracle48(row) for row in x]), rtol=1e-6, atol=1e-6)


def test_constant_vector_and_single_value_give_zeros() -> None:
    np.testing.assert_array_equal(statistical_features(np.full(10, 0.7)), np.zeros(48))
    np.testing.assert_array_equal(statistical_features(np.array([2.5])), np.zeros(48))
    np.testing.assert_array_equal(svm_factors(np.full((2, 6), 1.3)), np.zeros((2, 2)))


def test_short_vector_repeats_values_in_smallest_and_largest() -> None:
    x = np.array([3.0, 1.0, 2.0])  # n <= 5: the reference's partition(kth=5) raises
    f = statistical_features(x)
    np.testing.assert_allclose(f[23:28], np.array([1, 2, 3, 3, 3]) / 2.0)
    np.testing.assert_allclose(f[28:33], np.array([3, 2, 1, 1, 1]) / 2.0)


def test_unimodal_vector_has_va_zero_and_gradient_over_range() -> None:
    x = np.array([3.0, 2.0, 1.0, 2.0, 4.0, 5.0])  # one local minimum: the reference raises for pos 48
    f = statistical_features(x)
    assert f[47] == 0.0
    assert f[46] == pytest.approx(((2 - 1) + (2 - 1)) / 4.0)
    assert f[38] == 0.0 and f[39] == 0.0 and f[43] == 0.0  # spreads of a single minimum
    grad, va = svm_factors(x[None])[0]
    assert grad == pytest.approx(2.0) and va == 0.0


def test_ties_first_index_and_plateaus_are_not_minima() -> None:
    x = np.array([2.0, 0.0, 0.0, 2.0, 1.0, 3.0])  # plateau at the minimum; the only strict minimum is index 4
    mask = _local_minima_mask(x[None])[0]
    np.testing.assert_array_equal(np.flatnonzero(mask), [4])
    f = statistical_features(x)
    assert f[40] == 0.0  # smallest and second-smallest values tie
    assert f[46] == pytest.approx((2.0 - 0.0 + 0.0 - 0.0) / 3.0)  # k = 1, the first of the tie
    np.testing.assert_allclose(f, oracle48(x), rtol=1e-12, atol=1e-12)


def test_va_when_the_global_minimum_is_a_plateau() -> None:
    x = np.array([3.0, 0.0, 0.0, 3.0, 1.0, 3.0, 2.0, 3.0])  # minima at 4 (1.0) and 6 (2.0); k = 1 is not one
    f = statistical_features(x)
    assert f[47] == pytest.approx((2.0 - 1.0) / 3.0)
    np.testing.assert_allclose(f, oracle48(x), rtol=1e-12, atol=1e-12)


def test_tied_smallest_minima_give_zero_va() -> None:
    x = np.array([1.0, 0.0, 1.0, 0.0, 1.0, 0.5, 1.0])
    assert statistical_features(x)[47] == 0.0
    assert svm_factors(x[None])[0, 1] == 0.0


def test_integer_input_is_converted_and_empty_batch_allowed() -> None:
    xi = np.array([[4, 1, 3, 2, 5, 0, 6]])
    np.testing.assert_allclose(statistical_features(xi), statistical_features(xi.astype(float)))
    assert statistical_features(np.zeros((0, 7))).shape == (0, 48)
    assert monitor_features(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4))).shape == (0, 192)


def test_count_below_on_sorted_rows_equals_a_direct_count() -> None:
    """The coarse-then-fine search behind position 46, on long rows with ties, at and beyond both ends."""
    rng = np.random.default_rng(7)
    for n in (1, 5, 128, 129, 200, 4096):
        s = np.sort(rng.integers(0, 50, size=(12, n)).astype(np.float64), axis=1)
        values = np.concatenate([s[:6, rng.integers(0, n)], [-1.0, 0.0, 25.0, 49.0, 50.0, np.inf]])
        np.testing.assert_array_equal(_count_below(s, values), np.count_nonzero(s < values[:, None], axis=1))
        s32 = np.sort(rng.standard_normal((4, n)).astype(np.float32), axis=1)
        v32 = s32[:, rng.integers(0, n)] + np.float32(1e-7)
        np.testing.assert_array_equal(_count_below(s32, v32), np.count_nonzero(s32 < v32[:, None], axis=1))


def test_finiteness_check_accepts_large_values_whose_sum_overflows() -> None:
    x = np.full((3, 6), 3e38, dtype=np.float32)  # the float32 sum is inf: the element-wise test decides
    _check_finite(x, "x")
    x[1, 4] = np.inf
    with pytest.raises(VprfuseError, match=r"x: row 1 contains NaN or inf"):
        _check_finite(x, "x")
    x[1, 4] = 1.0
    x[2, 0] = np.nan
    with pytest.raises(VprfuseError, match=r"x: row 2 contains NaN or inf"):
        _check_finite(x, "x")


# ---------------------------------------------------------------------------------------------------------------
# Bad input.


def test_bad_input_raises_input_error_naming_argument_and_row() -> None:
    x = np.ones((4, 6))
    x[2, 3] = np.nan
    with pytest.raises(VprfuseError, match=r"x: row 2 .*NaN or inf"):
        statistical_features(x)
    with pytest.raises(VprfuseError, match="expected n >= 1"):
        statistical_features(np.zeros((3, 0)))
    with pytest.raises(VprfuseError, match="shape \\(\\)"):
        statistical_features(np.float64(1.0))
    with pytest.raises(VprfuseError, match="real numbers"):
        statistical_features(np.ones(5, dtype=complex))
    d = np.ones((3, 10))
    desc = np.ones((3, 8))
    with pytest.raises(VprfuseError, match="distances: .*empty reference set"):
        monitor_features(np.ones((3, 0)), desc, desc)
    with pytest.raises(VprfuseError, match="best_ref_desc: shape"):
        monitor_features(d, np.ones((3, 7)), desc)
    with pytest.raises(VprfuseError, match="distances: 2 rows but query_desc has 3"):
        monitor_features(d[:2], desc, desc)
    bad = desc.copy()
    bad[1, 0] = np.inf
    with pytest.raises(VprfuseError, match="query_desc: row 1"):
        monitor_features(d, desc, bad)
    with pytest.raises(VprfuseError, match="distances: shape \\(10,\\)"):
        distance_features(d[0])
    with pytest.raises(VprfuseError, match="distances: row 0"):
        svm_factors(np.array([[1.0, np.nan]]))
