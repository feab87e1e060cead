"""Matching with the topometric candidates: one pass beside the former two: ``python -m benchmarks.bench_observe``.

``observe()`` needs each frame's best match and monitor features (:func:`vprfuse.integrity.matching.match`) and,
for the topometric policies, its ``K = 256`` nearest references and the median of its distance vector. Until 0.2.0
these came from a second chunked pass over the distances after matching; ``match(..., candidates=K)`` now takes
them from the matching's own distance blocks. Both are timed here on the same random L2-normalised float32
descriptors (d = 756, the HOG descriptor's size; a 1 h log at 10 Hz against 4,000 references by default; each
timing the fastest of ``--repeat`` runs), with the 192-d features as ``observe()`` computes them for the MLP, and the
two results are compared. A last row times the standardised candidates (``standardise=True``, a lag of 60 queries),
whose per-query statistics run in query order in the calling thread.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from benchmarks.bench_features import random_descriptors
from benchmarks.timing import best_of
from vprfuse.integrity.matching import DEFAULT_MAX_ELEMENTS, MatchCandidates, iter_distance_chunks, match

K = 256


def second_pass(query: np.ndarray, ref: np.ndarray, k: int) -> MatchCandidates:
    """The former separate pass (0.2.0's ``observe.nearest_candidates``): distances again, chunk by chunk."""
    n_ref, n_q = ref.shape[0], query.shape[0]
    k = min(k, n_ref)
    index = np.empty((n_q, k), dtype=np.int32)
    dist = np.empty((n_q, k), dtype=np.float32)
    median = np.empty(n_q, dtype=np.float32)
    for sl, d in iter_distance_chunks(query, ref, max_elements=max(DEFAULT_MAX_ELEMENTS, n_ref)):
        part = np.argpartition(d, k - 1, axis=1)[:, :k]
        dk = np.take_along_axis(d, part, axis=1)
        order = np.argsort(dk, axis=1, kind="stable")
        index[sl] = np.take_along_axis(part, order, axis=1)
        dist[sl] = np.take_along_axis(dk, order, axis=1)
        median[sl] = np.median(d, axis=1)
    return MatchCandidates(index, dist, median)


def _best(fn, repeat: int):
    """:func:`benchmarks.timing.best_of` of ``fn``, and ``fn``'s result."""
    box = []
    return best_of(lambda: box.append(fn()), repeat), box[-1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--queries", type=int, default=36_000)
    ap.add_argument("--refs", type=int, default=4_000)
    ap.add_argument("--dim", type=int, default=756)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="smoke run: 3,000 x 1,000")
    args = ap.parse_args(argv)
    if args.quick:
        args.queries, args.refs, args.repeat = 3_000, 1_000, 1
    rng = np.random.default_rng(0)
    q, r = random_descriptors(rng, args.queries, args.dim), random_descriptors(rng, args.refs, args.dim)
    layouts = ("192", "distance")
    t_one, fused = _best(lambda: match(q, r, layouts=layouts, candidates=K), args.repeat)
    t_match, _ = _best(lambda: match(q, r, layouts=layouts), args.repeat)
    t_second, old = _best(lambda: second_pass(q, r, K), args.repeat)
    lag = 60  # 20 tolerances at 10 Hz and 1 m/s with a 0.3 m tolerance, about what observe() derives
    kw = {"layouts": layouts, "candidates": K, "standardise": True, "standardise_lag": lag}
    t_std, _ = _best(lambda: match(q, r, **kw), args.repeat)
    t_two = t_match + t_second
    c = fused.candidates
    same_index = float(np.mean(c.index == old.index))
    d_err = float(np.max(np.abs(c.distance - old.distance)))
    m_err = float(np.max(np.abs(c.row_median - old.row_median)))
    print(f"{args.queries} queries x {args.refs} references, d = {args.dim}, K = {K}, 192-d features, 2 cores")
    print()
    print("| implementation | wall (s) | queries / s |")
    print("|---|---|---|")
    print(f"| match(..., candidates=256): one pass | {t_one:.2f} | {args.queries / t_one:,.0f} |")
    print(f"| match, then the former second pass (baseline) | {t_two:.2f} | {args.queries / t_two:,.0f} |")
    print(f"| (of which the second pass) | {t_second:.2f} | |")
    print(f"| (match without candidates) | {t_match:.2f} | |")
    print(f"| match(..., candidates=256, standardise=True) | {t_std:.2f} | {args.queries / t_std:,.0f} |")
    print()
    print(f"speed-up {t_two / t_one:.2f}x; candidates: {same_index:.4%} of indices equal,")
    print(f"max |distance diff| {d_err:.2e}, max |median diff| {m_err:.2e} (one pass: exact best distance)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
