"""Single-frame VPR matching: descriptor distances, best matches, ground-truth labels and monitor features.

Follows the authors' code (``docs/paper.md`` §2): Euclidean distances between the
stored descriptors (not cosine), best match = ``argmin`` over all references (first index on ties), no sequence
matching. The label of a match compares two **reference** positions: the reference nearest to the query's
ground-truth position and the matched reference.

Distances come from one BLAS matrix product, ``||q||^2 + ||r||^2 - 2 q.r`` clamped at 0, then square-rooted,
computed a chunk of queries at a time so that the full query x reference matrix never exists at once.

GEMM precision: the products ``q.r`` run in float64 whatever the descriptors' dtype (float32 descriptors are cast a
block at a time, so no float64 copy of a large matrix exists). Float32 products would be twice as fast, but their
rounding depends on the BLAS kernel (OpenBLAS's Haswell and SkylakeX SGEMM kernels give distances 1e-6 apart), and
the monitor features and so every trained monitor would move between machines; float64 kernels differ by about
1e-16, below what the features and the monitor's float32-rounded output can show. The squared norms, the sum and
the square root are float64 too; the best match's distance is recomputed directly (exact where the GEMM form
cancels). :func:`match` runs BLAS on one thread; :func:`distance_matrix` and :func:`iter_distance_chunks` on BLAS's
own threads, so their products may differ from :func:`match`'s in the last bit.

One module, over 500 lines, because distances, best matches, labels and features share one chunked pass and its
memory bound.
"""

from __future__ import annotations

import os
import threading
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from vprfuse.errors import ConfigError, DataError, VprfuseError
from vprfuse.integrity.features import (
    LAYOUTS,
    N_FEATURES,
    _as_real_array,
    _check_finite,
    _features_and_svm,
    _features_blocks,
)

__all__ = [
    "DEFAULT_MAX_ELEMENTS",
    "GroundTruth",
    "MatchCandidates",
    "VPRMatches",
    "distance_matrix",
    "ground_truth",
    "iter_distance_chunks",
    "match",
]

DEFAULT_MAX_ELEMENTS = 2**24
"""Default bound on the query x reference matrix elements held at once (128 MiB of float64)."""

# Rows of one feature block in :func:`match`: about 2**18 distance elements (2 MiB float64), near the L2 size.
_TASK_ELEMENTS = 1 << 18
# Pseudo-queries of the prior in the standardised candidates: each reference's distance statistics start as the
# current query's own row mean and variance (an affine map of the row, which changes no ranking) and become the
# reference's own as queries accumulate.
_STANDARDISE_PRIOR = 10.0
# Queries per task of :func:`match`: single-threaded BLAS reaches its full speed from about 1000 rows.
_GEMM_ROWS = 1024
# Queries per BLAS call. A product's rounding depends on where its row falls in the BLAS kernel's tiles, which
# depends on the call's shape (OpenBLAS's SGEMM gives other bits for a row in a short trailing tile). Every call
# multiplies the same number of rows, aligned at multiples of it, so a query's products are the same bits however
# the queries are split into tasks or chunks. Calls of 256 rows run near the speed of one call of 1024.
_GEMM_BLOCK = 256
# References per float64 product call: the float32 references are cast this many at a time (32 MiB at d = 4096).
_REF_BLOCK = 1024
# Rows x references per block of the ground-truth nearest-reference search.
_GT_BLOCK_ELEMENTS = 1 << 22


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of a set of matches (docs/paper.md §2).

    Attributes
    ----------
    true_index : ndarray, shape (N,), int64
        Index of the reference whose position is nearest to each query's ground-truth position.
    error_m : ndarray, shape (N,), float64
        Distance (m) between the true reference's position and the matched reference's position.
    labels : ndarray, shape (N,), int64
        1 where ``error_m <= tolerance_m`` (the match is in tolerance), else 0.
    """

    true_index: np.ndarray
    error_m: np.ndarray
    labels: np.ndarray


@dataclass
class MatchCandidates:
    """The ``K`` nearest references of every query frame: a bounded, banded view of the whole distance vector.

    Parameters
    ----------
    index : ndarray of int, shape (N, K)
        Reference indices by ascending descriptor distance (column 0 is the best match).
    distance : ndarray, shape (N, K)
        Their distances (float32 is enough: only differences of about 1e-3 matter), or their standardised
        distances where ``standardised``.
    row_median : ndarray, shape (N,)
        Median distance of each frame's whole distance vector (the background level of a row).
    standardised : bool
        True where the distances are standardised per reference (:func:`match`, ``standardise=True``): ranked
        by ``(d_ij - m_j) / s_j``, with ``m_j`` and ``s_j`` the mean and standard deviation of reference ``j``'s
        distances to the queries more than the lag before ``i``.
    """

    index: np.ndarray
    distance: np.ndarray
    row_median: np.ndarray
    standardised: bool = False

    def __post_init__(self) -> None:
        self.index = np.asarray(self.index, dtype=np.int32)
        self.distance = np.asarray(self.distance, dtype=np.float32)
        self.row_median = np.asarray(self.row_median, dtype=np.float32)

    @property
    def k(self) -> int:
        """Candidates per frame."""
        return int(self.index.shape[1])

    def subset(self, index: np.ndarray | slice) -> MatchCandidates:
        """Rows ``index`` (frames)."""
        return MatchCandidates(self.index[index], self.distance[index], self.row_median[index], self.standardised)

    def validate(self, n: int, n_ref: int) -> None:
        """Raise :class:`~vprfuse.errors.VprfuseError` unless the shapes fit ``n`` frames and ``n_ref`` references."""
        if self.index.ndim != 2 or self.index.shape[0] != n or self.index.shape[1] < 1:
            raise VprfuseError(
                f"observations: field 'candidates.index' has shape {self.index.shape}, expected ({n}, K)"
            )
        if self.distance.shape != self.index.shape or self.row_median.shape != (n,):
            raise VprfuseError(
                f"observations: fields 'candidates.distance' {self.distance.shape} and 'candidates.row_median' "
                f"{self.row_median.shape} must have shapes {self.index.shape} and ({n},)"
            )
        if np.any(self.index < 0) or np.any(self.index >= n_ref):
            raise VprfuseError(f"observations: field 'candidates.index' must lie in [0, {n_ref})")
        if not (np.all(np.isfinite(self.distance)) and np.all(np.isfinite(self.row_median))):
            raise VprfuseError("observations: field 'candidates' has NaN or infinite distances")


@dataclass
class VPRMatches:
    """Best matches of a query set against a reference set, with the monitor features of each query.

    Attributes
    ----------
    match_index : ndarray, shape (N,), int64
        Index of each query's best-match (minimum-distance) reference.
    match_distance : ndarray, shape (N,), float64
        The best-match distance.
    features : dict of str to ndarray, each shape (N, k)
        One entry per requested layout (keys of :data:`vprfuse.integrity.features.LAYOUTS`); a monitor reads
        ``features[monitor.layout]``.
    candidates : MatchCandidates or None
        The nearest references of every query, where :func:`match` was asked for them.
    """

    match_index: np.ndarray
    match_distance: np.ndarray
    features: dict[str, np.ndarray]
    candidates: MatchCandidates | None = None


def distance_matrix(query_desc: np.ndarray, ref_desc: np.ndarray) -> np.ndarray:
    """Euclidean distances between every query and every reference descriptor.

    Parameters
    ----------
    query_desc : ndarray, shape (Nq, d)
        Query descriptors.
    ref_desc : ndarray, shape (Nr, d)
        Reference descriptors, ``Nr >= 1``.

    Returns
    -------
    ndarray, shape (Nq, Nr), float64
        ``sqrt(max(0, ||q||^2 + ||r||^2 - 2 q.r))``; see the module docstring for the GEMM precision.
    """
    qry, ref = _check_descriptors(query_desc, ref_desc)
    out = np.empty((qry.shape[0], ref.shape[0]))
    ref_sq = _squared_norms(ref)
    rows = _chunk_rows(ref.shape[0], DEFAULT_MAX_ELEMENTS)
    for sl, gram in _gram_chunks(qry, ref, rows):
        _finish_distances(gram, _squared_norms(qry[sl]), ref_sq, out[sl])
    return out


def iter_distance_chunks(
    query_desc: np.ndarray, ref_desc: np.ndarray, max_elements: int = DEFAULT_MAX_ELEMENTS
) -> Iterator[tuple[slice, np.ndarray]]:
    """Distances a chunk of consecutive queries at a time.

    Parameters
    ----------
    query_desc : ndarray, shape (Nq, d)
        Query descriptors.
    ref_desc : ndarray, shape (Nr, d)
        Reference descriptors, ``Nr >= 1``.
    max_elements : int
        Bound on the elements of each yielded chunk: chunks hold ``max(1, max_elements // Nr)`` queries. The
        matrix product behind a chunk uses one float64 scratch buffer of the same shape, and one
        of 256 queries where the chunk does not start and end on a multiple of 256.

    Yields
    ------
    slice
        The query rows of the chunk.
    ndarray, shape (chunk, Nr), float64
        Their distances to every reference (a new array each time).

    Raises
    ------
    DataError
        On bad descriptors or when ``max_elements < Nr`` (one query's distances would not fit).
    """
    qry, ref = _check_descriptors(query_desc, ref_desc)  # checked now, not at the first next()
    rows = _chunk_rows(ref.shape[0], max_elements)

    def chunks() -> Iterator[tuple[slice, np.ndarray]]:
        ref_sq = _squared_norms(ref)
        for sl, gram in _gram_chunks(qry, ref, rows):
            chunk = np.empty(gram.shape)
            _finish_distances(gram, _squared_norms(qry[sl]), ref_sq, chunk)
            yield sl, chunk

    return chunks()


def ground_truth(query_xy: np.ndarray, ref_xy: np.ndarray, match_index: np.ndarray, tolerance_m: float) -> GroundTruth:
    """True reference, match error and in-tolerance label of each query (docs/paper.md §2).

    The true reference is the reference nearest (Euclidean, x-y) to the query's ground-truth position, first
    index on ties. The error is measured between two reference positions, ``||ref_xy[true] - ref_xy[match]||``,
    as the authors' code does (not query pose to match pose, not along-track), and the label uses ``<=``.

    Parameters
    ----------
    query_xy : ndarray, shape (N, 2)
        Ground-truth query positions (m).
    ref_xy : ndarray, shape (Nr, 2)
        Reference positions (m), ``Nr >= 1``.
    match_index : ndarray, shape (N,), integer
        Each query's matched reference, in ``[0, Nr)``.
    tolerance_m : float
        In-tolerance distance (m), finite, ``>= 0`` (0.5 Office, 1.0 Campus in the paper).

    Returns
    -------
    GroundTruth
    """
    qxy = _check_xy(query_xy, "query_xy")
    rxy = _check_xy(ref_xy, "ref_xy")
    if rxy.shape[0] == 0:
        raise DataError("ref_xy: shape (0, 2); expected at least one reference position")
    idx = np.asarray(match_index)
    if idx.ndim != 1 or idx.shape[0] != qxy.shape[0]:
        raise DataError(f"match_index: shape {idx.shape}; expected ({qxy.shape[0]},), one index per query")
    if idx.size and idx.dtype.kind not in "iu":
        raise DataError(f"match_index: dtype {idx.dtype}; expected integer reference indices")
    idx = idx.astype(np.int64)
    bad = np.flatnonzero((idx < 0) | (idx >= rxy.shape[0]))
    if bad.size:
        raise DataError(
            f"match_index: row {bad[0]} is {idx[bad[0]]}; expected an index in [0, {rxy.shape[0]}) of ref_xy"
        )
    tol = float(tolerance_m)
    if not np.isfinite(tol) or tol < 0:
        raise ConfigError(f"tolerance_m: {tolerance_m!r}; expected a finite distance >= 0 (m)")

    true_index = np.empty(qxy.shape[0], dtype=np.int64)
    step = max(1, _GT_BLOCK_ELEMENTS // rxy.shape[0])
    for start in range(0, qxy.shape[0], step):
        block = qxy[start : start + step]
        dx = block[:, None, 0] - rxy[None, :, 0]
        dy = block[:, None, 1] - rxy[None, :, 1]
        true_index[start : start + step] = np.argmin(dx * dx + dy * dy, axis=1)
    error_m = np.hypot(*(rxy[true_index] - rxy[idx]).T)
    labels = (error_m <= tol).astype(np.int64)
    return GroundTruth(true_index=true_index, error_m=error_m, labels=labels)


def match(
    query_desc: np.ndarray,
    ref_desc: np.ndarray,
    layouts: Iterable[str] = ("192", "48", "svm", "distance"),
    max_elements: int = DEFAULT_MAX_ELEMENTS,
    progress: bool = False,
    workers: int | None = None,
    candidates: int = 0,
    standardise: bool = False,
    standardise_lag: int = 0,
) -> VPRMatches:
    """Best match of every query and the monitor features of the requested layouts, chunk by chunk.

    The queries are split into tasks shared by ``workers`` threads. A task's distances to all references come
    from one matrix product (single-threaded BLAS in each worker when there are several, so the products of
    different workers run side by side); its best matches and features are then computed a cache-sized block
    of queries at a time, so the full distance matrix never exists. The features are many short numpy calls,
    which threads slow down by contending for the GIL, so one worker at a time computes them while the others
    run their matrix products. The R block depends on the matched reference alone, so it is computed once per
    distinct matched reference of the whole call.

    Parameters
    ----------
    query_desc : ndarray, shape (Nq, d)
        Query descriptors, used as given (L2-normalised by the networks in the paper).
    ref_desc : ndarray, shape (Nr, d)
        Reference descriptors, ``Nr >= 1``.
    layouts : iterable of str
        Which feature layouts to compute, keys of :data:`vprfuse.integrity.features.LAYOUTS`: ``"192"``
        (:func:`~vprfuse.integrity.features.monitor_features`), ``"48"`` (the distance block alone), ``"svm"``
        (:func:`~vprfuse.integrity.features.svm_factors`), ``"distance"`` (the best-match distance, shape (N, 1)).
    max_elements : int
        Bound on the query x reference elements held at once: the tasks in flight together multiply at most
        ``max(256, max_elements // Nr)`` queries (products in float64; BLAS is called 256 queries
        at a time, so that a query's products do not depend on how the queries are split), and float64 distances exist
        for one block of about 2**18 elements per worker. The R statistics of the distinct matched references
        (48 float64 each, at most ``min(Nq, Nr)``) are kept for the whole call.
    progress : bool
        Show a tqdm bar over the queries.
    workers : int or None
        Threads; default: the CPUs this process may use. BLAS is limited to one thread for the duration of the
        call (``threadpoolctl``, process-wide), so the results are bitwise the same for any ``workers`` and
        ``max_elements`` (and so on machines with different core counts).
    candidates : int
        Also keep each query's ``candidates`` nearest references (capped at ``Nr``) with their distances and the
        median of its distance vector (:class:`MatchCandidates`), from the same distances; 0: none.
    standardise : bool
        Rank the candidates by each reference's standardised distance, ``(d_ij - m_j) / s_j``, where ``m_j`` and
        ``s_j`` are the mean and standard deviation of reference ``j``'s distances to the queries more than
        ``standardise_lag`` before ``i`` (causal; a prior of the query's own row statistics, worth 10 queries,
        covers the first ones). The lag keeps the queries that see the same place as ``i`` out of its
        statistics. A reference that is near every query (a "hub": a bland or degraded stretch of the map) then
        stops attracting the candidates. The best match itself, its distance and the features are unchanged, and
        the best match is always among the candidates. The standardisation runs in query order, in the calling
        thread; a few more tasks' distances (float32), and the last ``standardise_lag`` queries' (float64), are
        held.
    standardise_lag : int
        Queries just before ``i`` left out of its statistics (``standardise`` only).

    Returns
    -------
    VPRMatches
        ``features`` holds exactly the requested layouts. D statistics are float64, R, Q, V statistics in the
        descriptor dtype, as the reference computes them. The best-match distance is recomputed directly as
        ``||q - r_best||`` in float64 (and written into the distance vector before its statistics), so it is
        exact even for near-identical descriptors; the other distances carry the GEMM error of the module
        docstring.
    """
    qry, ref = _check_descriptors(query_desc, ref_desc)
    rows = _chunk_rows(ref.shape[0], max_elements)
    job = _MatchJob(qry, ref, _check_layouts(layouts), rows, workers, candidates, bool(standardise), standardise_lag)
    job.run(progress)
    cand = None
    if job.k:
        cand = MatchCandidates(job.cand_index, job.cand_distance, job.row_median, job.standardise)
    return VPRMatches(job.match_index, job.match_distance, job.features, cand)


class _MatchJob:
    """The steps of :func:`match` and the state they share: outputs, the R-block store, the work split."""

    def __init__(
        self,
        qry: np.ndarray,
        ref: np.ndarray,
        wanted: tuple[str, ...],
        rows: int,
        workers: int | None,
        candidates: int = 0,
        standardise: bool = False,
        standardise_lag: int = 0,
    ):
        self.qry, self.ref, self.ref_t = qry, ref, ref.T
        n_q, n_ref = qry.shape[0], ref.shape[0]
        self.match_index = np.empty(n_q, dtype=np.int64)
        self.match_distance = np.empty(n_q)
        self.features = {name: np.empty((n_q, LAYOUTS[name])) for name in wanted}
        self.k = int(min(max(0, candidates), n_ref))
        self.cand_index = np.empty((n_q, self.k), dtype=np.int32)
        self.cand_distance = np.empty((n_q, self.k), dtype=np.float32)
        self.row_median = np.empty(n_q if self.k else 0, dtype=np.float32)
        self.mid = sorted({(n_ref - 1) // 2, n_ref // 2})  # the middle one or two of a sorted row
        self.standardise = bool(standardise) and self.k > 0
        # running sums of every reference's distances (and squares) over the queries standardised so far
        self.col_sum = np.zeros(n_ref if self.standardise else 0)
        self.col_sq = np.zeros(n_ref if self.standardise else 0)
        self.n_seen = 0
        self.lag = max(0, int(standardise_lag))
        self.recent = np.empty((0, n_ref))  # the last `lag` queries' distances, not yet in the sums
        self.want_192 = "192" in self.features
        self.want_d_block = self.want_192 or "48" in self.features or "svm" in self.features
        self._split_work(n_q, n_ref, rows, workers)
        # R-block statistics of each distinct matched reference, computed once: slot[j] is reference j's row of store.
        self.store = np.empty((min(n_q, n_ref) if self.want_192 else 0, N_FEATURES))
        self.slot = np.full(n_ref if self.want_192 else 0, -1, dtype=np.intp)
        self.n_stored = 0
        # The statistics are many short numpy calls, which threads slow down by contending for the GIL: one thread
        # at a time computes them while the others run their matrix products, which hold no GIL.
        self.feature_lock = threading.Lock() if self.n_workers > 1 and self.want_d_block else nullcontext()
        self.ref_sq_job: Future[np.ndarray] | None = None

    def _split_work(self, n_q: int, n_ref: int, rows: int, workers: int | None) -> None:
        """Workers, queries per task (tasks in flight together hold at most ``rows`` queries' products), blocks."""
        n_workers = max(1, int(workers) if workers is not None else _available_cpus())
        self.task_rows = _GEMM_BLOCK * max(1, min(_GEMM_ROWS, rows // n_workers) // _GEMM_BLOCK)  # whole BLAS blocks
        self.n_workers = max(1, min(n_workers, rows // self.task_rows))  # tasks in flight hold at most max(rows, 256)
        self.block_rows = max(1, _TASK_ELEMENTS // n_ref)
        self.desc_rows = max(1, _TASK_ELEMENTS // self.ref.shape[1])
        self.tasks = _task_slices(n_q, self.task_rows, self.n_workers)

    def run(self, progress: bool) -> None:
        """Run every task, on a thread pool when there are several workers."""
        with (
            # Single-threaded BLAS always: workers run their products side by side, and the products' rounding
            # (which depends on BLAS's own thread count) is the same on every machine, so results do not depend on
            # the cores.
            threadpool_limits(limits=1, user_api="blas"),  # restored after the pool
            ThreadPoolExecutor(max_workers=self.n_workers) as pool,
            tqdm(total=self.qry.shape[0], unit="query", desc="VPR matching", disable=not progress) as bar,
        ):
            self.ref_sq_job = pool.submit(_squared_norms, self.ref)  # overlaps the first matrix products
            for task, (done, dist) in self._in_order(pool):
                if dist is not None:
                    self.standardised_candidates(task, dist)
                bar.update(done)

    def _in_order(self, pool: ThreadPoolExecutor) -> Iterator[tuple[slice, tuple[int, np.ndarray | None]]]:
        """Each task and its result, in query order, with at most ``n_workers + 1`` tasks' results pending."""
        if self.n_workers == 1:
            yield from ((task, self.query_task(task)) for task in self.tasks)
            return
        todo = iter(self.tasks)
        pending: deque[tuple[slice, Future]] = deque()
        for task in todo:
            pending.append((task, pool.submit(self.query_task, task)))
            if len(pending) > self.n_workers:
                break
        while pending:
            task, fut = pending.popleft()
            nxt = next(todo, None)
            if nxt is not None:
                pending.append((nxt, pool.submit(self.query_task, nxt)))
            yield task, fut.result()

    def query_task(self, task: slice) -> tuple[int, np.ndarray | None]:
        """One matrix product for some queries, then the rest a cache-sized block of queries at a time.

        Returns the number of queries and, where the candidates are standardised, their distances (float32)."""
        gram = _products(self.qry, self.ref_t, task, np.empty((task.stop - task.start, self.ref.shape[0])))
        keep = np.empty(gram.shape, dtype=np.float32) if self.standardise else None
        with self.feature_lock:
            for sub in range(0, gram.shape[0], self.block_rows):
                local = slice(sub, min(sub + self.block_rows, gram.shape[0]))
                out = None if keep is None else keep[local]
                self.distance_block(slice(task.start + local.start, task.start + local.stop), gram[local], out)
            # Descriptor blocks by their own block size (the distance blocks are short when Nr is large).
            for start in range(task.start, task.stop, self.desc_rows) if self.want_192 else ():
                self.descriptor_block(slice(start, min(start + self.desc_rows, task.stop)))
        return gram.shape[0], keep

    def distance_block(self, rows_q: slice, gram: np.ndarray, keep: np.ndarray | None = None) -> None:
        """Distances, best match and D block of some queries, from their products ``gram``; ``keep``: where to copy
        the distances for the standardised candidates (which are then chosen later, in query order)."""
        features = self.features
        dist = np.empty(gram.shape)
        q = self.qry[rows_q]
        assert self.ref_sq_job is not None  # submitted before the first task
        _finish_distances(gram, _squared_norms(q), self.ref_sq_job.result(), dist)
        best = np.argmin(dist, axis=1)
        self.match_index[rows_q] = best
        # The best match's distance, recomputed directly in float64 (exact where the GEMM form cancels).
        diff = np.subtract(q, self.ref[best], dtype=np.float64)
        best_d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        dist[np.arange(best.size), best] = best_d
        self.match_distance[rows_q] = best_d
        if keep is not None:
            keep[...] = dist
        elif self.k:
            self.candidates_block(rows_q, dist)
        if "distance" in features:
            features["distance"][rows_q, 0] = best_d
        if self.want_d_block:
            d_block, svm = _features_and_svm(dist)
            for name, value in (("48", d_block), ("svm", svm)):
                if name in features:
                    features[name][rows_q] = value
            if self.want_192:
                features["192"][rows_q, :N_FEATURES] = d_block

    def candidates_block(self, rows_q: slice, dist: np.ndarray) -> None:
        """The ``k`` nearest references of some queries (ascending), their distances and each row's median."""
        # numpy's vectorised sort is faster than its partition (np.median) on rows of thousands
        self.row_median[rows_q] = np.sort(dist, axis=1)[:, self.mid].mean(axis=1)
        rows = np.arange(dist.shape[0])[:, None]
        top = np.argpartition(dist, self.k - 1, axis=1)[:, : self.k]
        d_top = dist[rows, top]
        order = np.argsort(d_top, axis=1, kind="stable")
        self.cand_index[rows_q] = np.take_along_axis(top, order, axis=1)
        self.cand_distance[rows_q] = np.take_along_axis(d_top, order, axis=1)

    def standardised_candidates(self, task: slice, dist: np.ndarray) -> None:
        """The candidates of a task's queries by standardised distance; tasks must come in query order."""
        n0 = _STANDARDISE_PRIOR
        for sub in range(0, dist.shape[0], self.block_rows):
            d = dist[sub : sub + self.block_rows].astype(np.float64)
            b = d.shape[0]
            rows_q = slice(task.start + sub, task.start + sub + b)
            # Row r of the block sees the sums of every query more than `lag` before it: the running totals, plus
            # the queries that leave the lag window before it (one per row once the window is full). They are
            # added by one sequential cumulative sum, so the result does not depend on where blocks split.
            pool = np.vstack([self.recent, d]) if len(self.recent) else d
            j = np.arange(b) + len(self.recent) - self.lag  # pool row entering before row r + 1
            entering = np.zeros((b, d.shape[1]))
            valid = j >= 0
            entering[valid] = pool[j[valid]]
            sums = np.cumsum(np.vstack([self.col_sum[None], entering]), axis=0)
            sq = np.cumsum(np.vstack([self.col_sq[None], entering * entering]), axis=0)
            seen = self.n_seen + np.concatenate([[0], np.cumsum(valid)])
            self.col_sum, self.col_sq, self.n_seen = sums[-1].copy(), sq[-1].copy(), int(seen[-1])
            self.recent = pool[max(0, len(pool) - self.lag) :].copy() if self.lag else pool[:0]
            m0 = d.mean(axis=1, keepdims=True)
            v0 = d.var(axis=1, keepdims=True)
            n = (seen[:-1] + n0)[:, None]
            mean = (sums[:-1] + n0 * m0) / n
            var = (sq[:-1] + n0 * (v0 + m0 * m0)) / n - mean * mean
            z = (d - mean) / np.sqrt(np.maximum(var, 1e-18))
            self.candidates_block(rows_q, z)
            # the best match (which the monitor judges) is always a candidate: in place of the last one if need be
            best = self.match_index[rows_q]
            idx, dd = self.cand_index[rows_q], self.cand_distance[rows_q]
            for r in np.flatnonzero(~(idx == best[:, None]).any(axis=1)):
                idx[r, -1], dd[r, -1] = best[r], z[r, best[r]]
                order = np.argsort(dd[r], kind="stable")
                idx[r], dd[r] = idx[r, order], dd[r, order]

    def descriptor_block(self, rows_q: slice) -> None:
        """R, Q and V blocks of some queries whose best matches are known."""
        out = self.features["192"]
        q = self.qry[rows_q]
        best = self.match_index[rows_q]
        out[rows_q, 2 * N_FEATURES : 3 * N_FEATURES] = _features_blocks(q)
        out[rows_q, 3 * N_FEATURES :] = _features_blocks(np.subtract(self.ref[best], q))
        unique = np.unique(best)
        new = unique[self.slot[unique] < 0]
        self.store[self.n_stored : self.n_stored + new.size] = _features_blocks(self.ref[new])
        self.slot[new] = np.arange(self.n_stored, self.n_stored + new.size)
        self.n_stored += new.size
        out[rows_q, N_FEATURES : 2 * N_FEATURES] = self.store[self.slot[best]]


# ----------------------------------------------------------------------------------------------------------------
# Internals.


def _available_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _chunk_rows(n_ref: int, max_elements: int) -> int:
    try:
        limit = int(max_elements)
    except (TypeError, ValueError):
        raise ConfigError(f"max_elements: {max_elements!r}; expected a positive integer") from None
    if limit < n_ref:
        raise ConfigError(
            f"max_elements: {limit} is below the {n_ref} references; expected at least one query's distances"
        )
    return limit // n_ref


def _task_slices(n_q: int, max_rows: int, n_workers: int) -> list[slice]:
    """Query rows of the tasks of :func:`match`: at most ``max_rows`` each, shrinking towards both ends, whole
    :data:`_GEMM_BLOCK` blocks where ``max_rows`` is a multiple of it (the last task ends at ``n_q``).

    Guided scheduling: each task takes a ``2 n_workers``-th of the queries left (at least ``max_rows // 16``), so
    the last tasks are short and no worker sits idle long at the end. The first is half as long: its worker has
    finished its features by the time the second worker's first product is done, and from then on the workers
    alternate between products and features instead of queueing for the features together.
    """
    if n_workers == 1:
        return [slice(start, min(start + max_rows, n_q)) for start in range(0, n_q, max_rows)]
    smallest = max(1, max_rows // 16)
    slices: list[slice] = []
    start = 0
    while start < n_q:
        size = min(max_rows, max(smallest, -(-(n_q - start) // (2 * n_workers))))
        size = max(1, size // 2) if not slices else size
        size = min(max_rows, -(-size // _GEMM_BLOCK) * _GEMM_BLOCK)
        slices.append(slice(start, min(start + size, n_q)))
        start += size
    return slices


def _squared_norms(desc: np.ndarray) -> np.ndarray:
    """Float64 squared row norms, cast a block at a time (no float64 copy of a large float32 matrix)."""
    out = np.empty(desc.shape[0])
    step = max(1, (1 << 20) // max(desc.shape[1], 1))
    for start in range(0, desc.shape[0], step):
        block = desc[start : start + step].astype(np.float64, copy=False)
        out[start : start + step] = np.einsum("ij,ij->i", block, block)
    return out


def _gram_chunks(qry: np.ndarray, ref: np.ndarray, rows: int) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield (query rows, q.r products) per chunk; the product buffer is reused, so consume it before the next."""
    buffer = np.empty((min(rows, qry.shape[0]), ref.shape[0]))
    ref_t = ref.T
    partial = _PartialBlock()  # a block two chunks share is multiplied once
    for start in range(0, qry.shape[0], rows):
        stop = min(start + rows, qry.shape[0])
        yield slice(start, stop), _products(qry, ref_t, slice(start, stop), buffer[: stop - start], partial)


@dataclass
class _PartialBlock:
    """The products of the last :data:`_GEMM_BLOCK` block that :func:`_products` needed only part of."""

    start: int = -1
    products: np.ndarray | None = None


def _products(
    qry: np.ndarray, ref_t: np.ndarray, rows: slice, out: np.ndarray, partial: _PartialBlock | None = None
) -> np.ndarray:
    """``out = qry[rows] @ ref_t`` by BLAS calls of exactly :data:`_GEMM_BLOCK` rows each, aligned at its
    multiples. A block only partly in ``rows`` (or past the last query, padded with zero rows, which change no
    other row's bits) is multiplied into ``partial``, and reused from there by the next call that needs it."""
    n_q, b = qry.shape[0], _GEMM_BLOCK
    partial = _PartialBlock() if partial is None else partial
    for lo in range(rows.start - rows.start % b, rows.stop, b):
        hi = lo + b
        if lo >= rows.start and hi <= rows.stop:
            _matmul64(qry[lo:hi], ref_t, out[lo - rows.start : hi - rows.start])
            continue
        if partial.start != lo:
            if partial.products is None:
                partial.products = np.empty((b, ref_t.shape[1]))
            block = qry[lo:hi]
            if block.shape[0] < b:
                block = np.concatenate([block, np.zeros((b - block.shape[0], qry.shape[1]), dtype=qry.dtype)])
            _matmul64(block, ref_t, partial.products)
            partial.start = lo
        keep = slice(max(lo, rows.start), min(hi, rows.stop, n_q))
        assert partial.products is not None  # filled when partial.start was set to lo
        out[keep.start - rows.start : keep.stop - rows.start] = partial.products[keep.start - lo : keep.stop - lo]
    return out


def _matmul64(block: np.ndarray, ref_t: np.ndarray, out: np.ndarray) -> None:
    """``out = block @ ref_t`` in float64, shape (b, Nr): the references cast :data:`_REF_BLOCK` at a time, at
    fixed offsets (so that a product's bits do not depend on how the queries were split)."""
    q = block.astype(np.float64, copy=False)
    for c in range(0, ref_t.shape[1], _REF_BLOCK):
        r = ref_t[:, c : c + _REF_BLOCK].astype(np.float64, copy=False)
        np.matmul(q, r, out=out[:, c : c + _REF_BLOCK])


def _finish_distances(gram: np.ndarray, qry_sq: np.ndarray, ref_sq: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out = sqrt(max(0, ||q||^2 + ||r||^2 - 2 q.r))`` in float64, from the products ``gram``."""
    np.multiply(gram, -2.0, out=out)
    out += qry_sq[:, None]
    out += ref_sq[None, :]
    if out.size and out.min() < 0.0:  # rounding below 0 happens only for near-identical descriptors
        np.maximum(out, 0.0, out=out)
    np.sqrt(out, out=out)
    return out


def _check_descriptors(query_desc: object, ref_desc: object) -> tuple[np.ndarray, np.ndarray]:
    """Validate a query/reference descriptor pair and bring both to one float dtype."""
    qry = _as_real_array(query_desc, "query_desc")
    ref = _as_real_array(ref_desc, "ref_desc")
    for arr, name, rows in ((qry, "query_desc", "Nq"), (ref, "ref_desc", "Nr")):
        if arr.ndim != 2:
            raise DataError(f"{name}: shape {arr.shape}; expected a 2-D array ({rows}, d)")
    if ref.shape[0] == 0:
        raise DataError(f"ref_desc: shape {ref.shape}; expected a non-empty reference set (Nr >= 1)")
    if ref.shape[1] == 0:
        raise DataError(f"ref_desc: shape {ref.shape}; expected descriptors of dimension d >= 1")
    if qry.shape[1] != ref.shape[1]:
        raise DataError(
            f"query_desc: descriptor dimension {qry.shape[1]} differs from ref_desc's {ref.shape[1]}; "
            "expected the same d"
        )
    _check_finite(ref, "ref_desc")
    _check_finite(qry, "query_desc")
    common = np.result_type(qry.dtype, ref.dtype)
    return qry.astype(common, copy=False), ref.astype(common, copy=False)


def _check_layouts(layouts: Iterable[str] | str) -> tuple[str, ...]:
    from vprfuse.integrity.consistency import SEQUENCE_LAYOUTS

    names = (layouts,) if isinstance(layouts, str) else tuple(layouts)
    for name in names:
        if name in SEQUENCE_LAYOUTS:
            raise ConfigError(
                f"layouts: {name!r} needs odometry and reference poses; match the descriptor layouts, then call "
                "vprfuse.integrity.consistency.add_sequence_layouts"
            )
        if name not in LAYOUTS:
            raise ConfigError(f"layouts: unknown layout {name!r}; expected some of {sorted(LAYOUTS)}")
    return tuple(dict.fromkeys(names))


def _check_xy(values: object, name: str) -> np.ndarray:
    arr = _as_real_array(values, name).astype(np.float64, copy=False)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise DataError(f"{name}: shape {arr.shape}; expected (N, 2) x, y positions (m)")
    _check_finite(arr, name)
    return arr
