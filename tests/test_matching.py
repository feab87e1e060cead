"""Tests of vprfuse.integrity.matching: distances (and their float32 GEMM error), chunking, best matches, labels,
features per layout and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from vprfuse.errors import VprfuseError
from vprfuse.integrity.features import distance_features, monitor_features, svm_factors
from vprfuse.integrity.matching import (
    GroundTruth,
    VPRMatches,
    _MatchJob,
    _task_slices,
    distance_matrix,
    ground_truth,
    iter_distance_chunks,
    match,
)


def _unit_rows(rng: np.random.Generator, n: int, d: int, dtype: type = np.float32) -> np.ndarray:
    x = rng.standard_normal((n, d))
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(dtype)


def _exact_distances(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Float64 distances by explicit differences (no cancellation)."""
    diff = q.astype(np.float64)[:, None, :] - r.astype(np.float64)[None, :, :]
    return np.sqrt((diff * diff).sum(axis=-1))


def test_example192_distances_and_match_reproduce_reference(reference_examples: dict) -> None:
    ex = reference_examples["example192"]
    refs = np.array(ex["ref_feats"])
    query = np.array(ex["qry_feat"])[None]
    np.testing.assert_allclose(distance_matrix(query, refs)[0], ex["distance_vector"], rtol=0, atol=1e-9)
    result = match(query, refs)
    assert isinstance(result, VPRMatches)
    assert result.match_index.tolist() == [ex["match_index_0based"]]
    np.testing.assert_allclose(result.features["192"][0], ex["features192"], rtol=0, atol=1e-9)


def test_float64_descriptors_match_explicit_differences() -> None:
    rng = np.random.default_rng(0)
    q, r = _unit_rows(rng, 30, 64, np.float64), _unit_rows(rng, 50, 64, np.float64)
    np.testing.assert_allclose(distance_matrix(q, r), _exact_distances(q, r), rtol=0, atol=1e-7)


def test_gemm_error_on_float32_descriptors_is_bounded_against_exact() -> None:
    """The documented precision: float64 products of float32 descriptors, squared distances within 1e-12 absolute
    for L2-normalised rows (d = 4096), so that no BLAS kernel's rounding reaches the features."""
    rng = np.random.default_rng(1)
    q, r = _unit_rows(rng, 40, 4096), _unit_rows(rng, 120, 4096)
    r[:3] = q[:3]  # identical descriptors: the worst case for the GEMM form
    r[3:6] = q[3:6] + np.float32(1e-3) * rng.standard_normal((3, 4096)).astype(np.float32)
    got = distance_matrix(q, r)
    exact = _exact_distances(q, r)
    assert got.dtype == np.float64
    assert np.abs(got**2 - exact**2).max() <= 1e-12
    assert np.abs(got - exact)[exact > 0.5].max() <= 1e-12
    # The best-match distance from match() is recomputed directly: exact even for identical descriptors.
    result = match(q, r, layouts=("distance",))
    np.testing.assert_allclose(result.match_distance, exact.min(axis=1), rtol=0, atol=1e-12)
    assert result.match_index[:3].tolist() == [0, 1, 2]
    np.testing.assert_array_equal(result.features["distance"][:, 0], result.match_distance)


def test_chunks_equal_unchunked_and_respect_max_elements() -> None:
    """BLAS is called on blocks of one shape, so chunks agree with the whole bit for bit (float32 and float64)."""
    rng = np.random.default_rng(2)
    q, r = _unit_rows(rng, 600, 16, np.float64), _unit_rows(rng, 7, 16, np.float64)
    full = distance_matrix(q, r)
    for max_elements in (7, 20, 50, 7 * 23, 7 * 260, 10**6):
        chunks = list(iter_distance_chunks(q, r, max_elements=max_elements))
        for sl, chunk in chunks:
            assert chunk.shape == (sl.stop - sl.start, 7)
            assert chunk.size <= max_elements
        assert [sl.start for sl, _ in chunks] == list(range(0, 600, max(1, max_elements // 7)))
        np.testing.assert_array_equal(np.concatenate([c for _, c in chunks]), full)
    q32, r32 = q.astype(np.float32), r.astype(np.float32)
    for max_elements in (7, 7 * 37, 7 * 260):
        chunks32 = np.concatenate([c for _, c in iter_distance_chunks(q32, r32, max_elements=max_elements)])
        np.testing.assert_array_equal(chunks32, distance_matrix(q32, r32))
    # Each yielded chunk is its own array, safe to keep.
    kept = list(iter_distance_chunks(q, r, max_elements=14))
    assert len({id(c) for _, c in kept}) == len(kept)
    with pytest.raises(VprfuseError, match="max_elements: 6 is below the 7 references"):
        iter_distance_chunks(q, r, max_elements=6)  # raised at the call, before any iteration


def test_match_features_equal_monitor_features_and_chunking_changes_nothing() -> None:
    rng = np.random.default_rng(3)
    q, r = _unit_rows(rng, 37, 32, np.float64), _unit_rows(rng, 60, 32, np.float64)
    whole = match(q, r, max_elements=10**6, workers=1)
    assert set(whole.features) == {"192", "48", "svm", "distance"}
    assert whole.match_index.dtype == np.int64 and whole.match_distance.dtype == np.float64
    dist = distance_matrix(q, r)
    np.testing.assert_array_equal(whole.match_index, np.argmin(dist, axis=1))
    rows = np.arange(len(q))
    dist[rows, whole.match_index] = whole.match_distance  # match() refines the best distance
    np.testing.assert_allclose(
        whole.features["192"], monitor_features(dist, r[whole.match_index], q), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(whole.features["48"], distance_features(dist), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(whole.features["svm"], svm_factors(dist), rtol=1e-12, atol=1e-12)
    # float32 descriptors: the R, Q, V blocks do not depend on the GEMM and match monitor_features exactly.
    q32, r32 = q.astype(np.float32), r.astype(np.float32)
    m32 = match(q32, r32, layouts=("192",))
    np.testing.assert_array_equal(m32.match_index, whole.match_index)
    ref_blocks = monitor_features(dist, r32[m32.match_index], q32)[:, 48:]
    np.testing.assert_array_equal(m32.features["192"][:, 48:], ref_blocks)
    for max_elements, workers in ((60, 1), (60 * 5, 2), (60 * 36, 3)):
        part = match(q, r, max_elements=max_elements, workers=workers)
        np.testing.assert_array_equal(part.match_index, whole.match_index)
        np.testing.assert_allclose(part.match_distance, whole.match_distance, rtol=0, atol=1e-14)
        for name in whole.features:
            np.testing.assert_allclose(part.features[name], whole.features[name], rtol=1e-9, atol=1e-9)


def test_repeated_matches_across_tasks_share_the_reference_statistics() -> None:
    """The R block is computed once per distinct matched reference over the whole call, whatever the task."""
    rng = np.random.default_rng(8)
    r = _unit_rows(rng, 40, 24)
    picks = rng.integers(0, 12, size=90)  # many queries per matched reference, spread over many tasks
    q = (r[picks] + np.float32(0.05) * rng.standard_normal((90, 24)).astype(np.float32)).astype(np.float32)
    result = match(q, r, layouts=("192",), max_elements=40 * 8, workers=2)
    dist = distance_matrix(q, r)
    np.testing.assert_array_equal(result.match_index, np.argmin(dist, axis=1))
    f = result.features["192"]
    expected = monitor_features(dist, r[result.match_index], q)
    np.testing.assert_array_equal(f[:, 48:], expected[:, 48:])  # R, Q, V: float32 statistics, exact
    np.testing.assert_allclose(f[:, :48], expected[:, :48], rtol=1e-6, atol=1e-6)  # D: GEMM rounding only
    for j in np.unique(result.match_index):
        rows = f[result.match_index == j, 48:96]
        np.testing.assert_array_equal(rows, np.broadcast_to(rows[0], rows.shape))


def test_task_slices_cover_the_queries_in_order_within_the_bound() -> None:
    for n_q, max_rows, n_workers in ((8000, 1024, 2), (3000, 1024, 2), (5, 2, 2), (1, 1, 3), (100, 12, 3), (0, 4, 2)):
        tasks = _task_slices(n_q, max_rows, n_workers)
        assert [t.start for t in tasks] == [0, *(t.stop for t in tasks)][: len(tasks)]
        assert (tasks[-1].stop if tasks else 0) == n_q
        sizes = [t.stop - t.start for t in tasks]
        assert all(1 <= size <= max_rows for size in sizes)
        assert sizes[1:] == sorted(sizes[1:], reverse=True)  # shrinking towards the end
        if n_q > 2 * max_rows:  # a short first task, then shrinking from the full size
            assert sizes[0] <= sizes[1] and sizes[-1] < max_rows
    assert [t.stop - t.start for t in _task_slices(8000, 1024, 2)][:3] == [512, 1024, 1024]
    for n_q in (8000, 3000, 300):  # whole BLAS blocks, so a query's products do not depend on the split
        assert all(t.start % 256 == 0 for t in _task_slices(n_q, 1024, 2))
    assert [t.stop - t.start for t in _task_slices(10, 4, 1)] == [4, 4, 2]


def test_tasks_in_flight_hold_no_more_queries_than_max_elements_allows() -> None:
    """Whole 256-query BLAS blocks per task, and no more tasks in flight than the bound (or one block) holds."""
    q, r = np.zeros((3000, 4), np.float32), np.zeros((10, 4), np.float32)
    for rows, workers in ((300, 4), (5000, 16), (1, 2), (600, 2), (10**6, 3)):
        job = _MatchJob(q, r, ("distance",), rows, workers)
        assert job.task_rows % 256 == 0
        assert job.n_workers * job.task_rows <= max(rows, 256), (rows, workers, job.n_workers, job.task_rows)


def test_match_computes_only_requested_layouts_and_shows_progress(capsys: pytest.CaptureFixture) -> None:
    rng = np.random.default_rng(4)
    q, r = _unit_rows(rng, 5, 8), _unit_rows(rng, 9, 8)
    result = match(q, r, layouts=("svm",), progress=True)
    assert set(result.features) == {"svm"} and result.features["svm"].shape == (5, 2)
    assert "VPR matching" in capsys.readouterr().err
    assert set(match(q, r, layouts="48").features) == {"48"}
    empty = match(q[:0], r)
    assert empty.match_index.shape == (0,) and empty.features["192"].shape == (0, 192)


def test_ties_pick_the_first_reference() -> None:
    r = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [1.0, 0.0]])
    q = np.array([[0.0, 1.0], [1.0, 0.0]])
    assert match(q, r, layouts=()).match_index.tolist() == [1, 0]


def test_ground_truth_hand_case_labels_use_less_or_equal() -> None:
    ref_xy = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.5, 0.0], [1.5, 2.0]])
    query_xy = np.array([[0.1, 0.2], [0.9, -0.1], [1.4, 0.0], [1.6, 1.9], [0.26, 0.0]])
    match_index = np.array([0, 1, 0, 3, 4])
    gt = ground_truth(query_xy, ref_xy, match_index, tolerance_m=0.5)
    assert isinstance(gt, GroundTruth)
    assert gt.true_index.tolist() == [0, 2, 3, 4, 1]
    np.testing.assert_allclose(gt.error_m, [0.0, 0.5, 1.5, 2.0, np.hypot(1.0, 2.0)])
    assert gt.labels.tolist() == [1, 1, 0, 0, 0]  # error exactly 0.5 m is in tolerance (<=)
    assert gt.labels.dtype == np.int64 and gt.true_index.dtype == np.int64
    # The error is reference-to-reference: the query's own offset from the route does not count.
    assert ground_truth(query_xy + [0.0, 0.04], ref_xy, match_index, 0.5).labels.tolist() == [1, 1, 0, 0, 0]


def test_ground_truth_many_queries_in_blocks_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    ref_xy = np.cumsum(rng.random((3000, 2)), axis=0)
    query_xy = ref_xy[rng.integers(0, 3000, 2500)] + rng.normal(0, 0.3, (2500, 2))
    match_index = rng.integers(0, 3000, 2500)
    gt = ground_truth(query_xy, ref_xy, match_index, 1.0)
    brute = np.argmin(np.linalg.norm(query_xy[:, None] - ref_xy[None], axis=-1), axis=1)
    np.testing.assert_array_equal(gt.true_index, brute)
    np.testing.assert_allclose(gt.error_m, np.linalg.norm(ref_xy[brute] - ref_xy[match_index], axis=1))


def test_bad_input_raises_input_error() -> None:
    rng = np.random.default_rng(6)
    q, r = _unit_rows(rng, 4, 8), _unit_rows(rng, 6, 8)
    with pytest.raises(VprfuseError, match="ref_desc: .*non-empty reference set"):
        match(q, r[:0])
    with pytest.raises(VprfuseError, match="query_desc: descriptor dimension 7 differs"):
        distance_matrix(q[:, :7], r)
    with pytest.raises(VprfuseError, match="query_desc: shape \\(8,\\)"):
        match(q[0], r)
    bad = r.copy()
    bad[4, 2] = np.nan
    with pytest.raises(VprfuseError, match="ref_desc: row 4 contains NaN"):
        match(q, bad)
    with pytest.raises(VprfuseError, match="layouts: unknown layout '96'"):
        match(q, r, layouts=("192", "96"))
    xy = np.zeros((4, 2))
    with pytest.raises(VprfuseError, match="match_index: row 2 is 6"):
        ground_truth(xy, xy[:6], np.array([0, 1, 6, 0]), 0.5)
    with pytest.raises(VprfuseError, match="match_index: dtype float64"):
        ground_truth(xy, xy, np.zeros(4), 0.5)
    with pytest.raises(VprfuseError, match="match_index: shape \\(3,\\)"):
        ground_truth(xy, xy, np.zeros(3, dtype=int), 0.5)
    with pytest.raises(VprfuseError, match="tolerance_m"):
        ground_truth(xy, xy, np.zeros(4, dtype=int), -1.0)
    with pytest.raises(VprfuseError, match="query_xy: shape \\(4, 3\\)"):
        ground_truth(np.zeros((4, 3)), xy, np.zeros(4, dtype=int), 0.5)
    nan_xy = xy.copy()
    nan_xy[3, 1] = np.inf
    with pytest.raises(VprfuseError, match="query_xy: row 3"):
        ground_truth(nan_xy, xy, np.zeros(4, dtype=int), 0.5)


def test_match_is_bitwise_independent_of_workers_and_chunking():
    """Results must not depend on the machine's core count: same bits for any workers / max_elements."""
    rng = np.random.default_rng(7)
    ref = rng.normal(size=(700, 96)).astype(np.float32)
    qry = (ref[rng.integers(0, 700, 333)] + 0.3 * rng.normal(size=(333, 96))).astype(np.float32)
    runs = [
        match(qry, ref, layouts=("192", "svm", "distance"), workers=w, max_elements=m)
        for w, m in ((1, 2**24), (2, 2**24), (2, 700 * 5), (3, 700 * 1), (1, 700 * 37))
    ]
    for other in runs[1:]:
        np.testing.assert_array_equal(other.match_index, runs[0].match_index)
        np.testing.assert_array_equal(other.match_distance, runs[0].match_distance)
        for k, v in runs[0].features.items():
            np.testing.assert_array_equal(other.features[k], v)


def _hub_world(rng: np.random.Generator, n: int = 300, n_ref: int = 120, d: int = 64):
    """Queries drive the references in order under a shared appearance change (e.g. snow), and reference 0 shows
    little but that change: a "hub" that is near every query."""
    ref = _unit_rows(rng, n_ref, d, np.float64)
    change = _unit_rows(rng, 1, d, np.float64)[0]
    ref[0] = change
    truth = np.maximum(np.minimum(np.arange(n) * n_ref // n, n_ref - 1), 1)
    qry = 0.6 * ref[truth] + 0.62 * change + 0.5 * rng.standard_normal((n, d)) / np.sqrt(d)
    qry /= np.linalg.norm(qry, axis=1, keepdims=True)
    return qry, ref, truth


def test_standardised_candidates_demote_a_hub_and_keep_the_best_match() -> None:
    qry, ref, truth = _hub_world(np.random.default_rng(3))
    raw = match(qry, ref, layouts=("distance",), candidates=8).candidates
    std = match(qry, ref, layouts=("distance",), candidates=8, standardise=True)
    c = std.candidates
    assert c.standardised and not raw.standardised
    late = slice(100, None)  # once the statistics have seen enough queries
    hub_raw, hub_std = (np.mean(x.index[late, 0] == 0) for x in (raw, c))
    true_raw, true_std = (np.mean(x.index[late, 0] == truth[late]) for x in (raw, c))
    assert hub_raw > 0.2 and hub_std < hub_raw / 4, (hub_raw, hub_std)
    assert true_std > true_raw + 0.1, (true_raw, true_std)
    assert np.all((c.index == std.match_index[:, None]).any(axis=1))  # the monitor's match is always a candidate
    assert np.all(np.diff(c.distance, axis=1) >= 0)
    np.testing.assert_array_equal(std.match_index, match(qry, ref, layouts=("distance",)).match_index)


def test_standardised_candidates_are_causal_and_start_as_the_raw_ranking() -> None:
    qry, ref, _ = _hub_world(np.random.default_rng(4))
    full = match(qry, ref, layouts=("distance",), candidates=8, standardise=True, standardise_lag=5).candidates
    head = match(qry[:150], ref, layouts=("distance",), candidates=8, standardise=True, standardise_lag=5)
    np.testing.assert_array_equal(head.candidates.index, full.index[:150])  # later queries change nothing before
    raw = match(qry, ref, layouts=("distance",), candidates=8).candidates
    # within the lag no statistics exist yet: the standardisation is an affine map of each row
    np.testing.assert_array_equal(full.index[:6], raw.index[:6])


def test_standardised_candidates_do_not_depend_on_workers_or_chunking() -> None:
    qry, ref, _ = _hub_world(np.random.default_rng(5), n=900)
    kw = {"layouts": ("distance",), "candidates": 16, "standardise": True, "standardise_lag": 7}
    a = match(qry, ref, workers=1, **kw).candidates
    for workers, max_elements in ((2, 2**24), (2, 60 * 120), (3, 7 * 120)):
        b = match(qry, ref, workers=workers, max_elements=max_elements, **kw).candidates
        np.testing.assert_array_equal(a.index, b.index)
        np.testing.assert_array_equal(a.distance, b.distance)
        np.testing.assert_array_equal(a.row_median, b.row_median)
