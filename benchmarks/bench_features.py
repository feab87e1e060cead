"""Speed of the chunked 192-d monitor-feature pipeline (distances included) beside a per-query implementation.

Run ``python -m benchmarks.bench_features`` (``--quick`` for a smoke run). Descriptors are random, L2-normalised
float32 (d = 4096 by default, NetVLAD's size). ``vprfuse.integrity.matching.match`` computes the distances to every
reference by float32 GEMM and the 4 x 48 statistics vectorised over blocks of queries, over worker threads (each
``match`` timing is the fastest of ``--repeat`` runs, so that other load on the machine counts less). The
baseline does one query at a time, as the reference code does: its distance vector (one BLAS matrix-vector product
with precomputed reference norms), then the four 48-feature blocks with plain per-vector numpy code
(``np.percentile``, ``np.partition``, ``np.median``, ...). The baseline is timed on a subset of the queries in the
same run and checked against ``match`` on that subset. Peak memory: the process's maximum resident set (which
includes the descriptor matrices) and the tracemalloc peak of one ``match`` call on two chunks of queries.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import tracemalloc

import numpy as np

from vprfuse.integrity.matching import DEFAULT_MAX_ELEMENTS, VPRMatches, match

TARGET_QPS = 5_000.0
TARGET_RATIO = 30.0


def random_descriptors(rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
    """``n`` random L2-normalised float32 descriptors, shape (n, dim)."""
    x = rng.standard_normal((n, dim), dtype=np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return x


def naive_features48(x: np.ndarray) -> np.ndarray:
    """The 48 statistics of one vector, written the obvious way (one vector at a time, like the reference)."""
    n = x.size
    p = np.percentile(x, np.arange(0, 101, 5))
    r = p[20] - p[0]
    smallest = np.sort(np.partition(x, 4)[:5]) if n > 5 else np.sort(x)
    largest = np.sort(np.partition(x, n - 5)[-5:])[::-1] if n > 5 else np.sort(x)[::-1]
    inner = (x[1:-1] < x[:-2]) & (x[1:-1] < x[2:])
    idx = np.flatnonzero(np.concatenate(([x[1] > x[0]], inner, [x[-1] < x[-2]])))
    mv = x[idx]
    k = int(np.argmin(x))
    v = (np.abs(mv - x[k]) / r) * (np.abs(idx - k) / n)
    eps = np.median(x[max(0, k - 10) : min(n, k + 10)])
    if k == 0:
        grad = x[1] - x[0]
    elif k == n - 1:
        grad = x[n - 2] - x[n - 1]
    else:
        grad = (x[k - 1] - x[k]) + (x[k + 1] - x[k])
    lowest = np.sort(mv)
    f = np.concatenate(
        [
            [np.mean(x) / r, np.std(x) / r],
            p / r,
            np.pad(smallest, (0, 5 - smallest.size), mode="edge") / r,
            np.pad(largest, (0, 5 - largest.size), mode="edge") / r,
            [
                np.sum(x) / (r * n),
                r / p[20],
                (p[15] - p[5]) / r / r,
                np.mean(x) / p[10] / r,
                (p[15] - p[10]) / (p[15] - p[5]),
                np.std(mv) / r,
                np.std(idx) / n,
                abs(np.sort(x)[0] - np.sort(x)[1]) / r,
                0.0,
                np.mean(v),
                np.std(v) / (v.max() - v.min()),
                abs(eps - x[k]) / r,
                np.sum(x < eps) / n,
                grad / r,
                (lowest[1] - lowest[0]) / r,
            ],
        ]
    ).astype(np.float64)
    f[~np.isfinite(f)] = 0.0
    return f


class Clock:
    """Wall-clock and process CPU seconds of a block (CPU time is less sensitive to other load)."""

    def __enter__(self) -> Clock:
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu


def baseline(queries: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    """Per-query pipeline; returns (features [N, 192], wall seconds per stage).

    Distances as the reference's ``m2m_dist`` computes them, from explicit differences (``norm(refs - q)``);
    the stage ``gemv`` times the same distances by one BLAS matrix-vector product instead, for comparison.
    """
    ref_sq = np.einsum("ij,ij->i", refs, refs, dtype=np.float64)
    out = np.empty((len(queries), 192))
    seconds = {"distances": 0.0, "gemv": 0.0, "features": 0.0}
    for i, q in enumerate(queries):
        t0 = time.perf_counter()
        d = np.linalg.norm(refs - q, axis=1).astype(np.float64)
        t1 = time.perf_counter()
        np.sqrt(np.maximum(ref_sq + float(q @ q) - 2.0 * (refs @ q), 0.0))
        t2 = time.perf_counter()
        r = refs[int(np.argmin(d))]
        out[i] = np.concatenate([naive_features48(v) for v in (d, r, q, r - q)])
        seconds["distances"] += t1 - t0
        seconds["gemv"] += t2 - t1
        seconds["features"] += time.perf_counter() - t2
    return out, seconds


def _max_rss_mib() -> float:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024.0 if sys.platform != "darwin" else rss / 2**20  # Linux: KiB, macOS: bytes


def run_case(
    n_ref: int, dim: int, n_queries: int, n_base: int, workers: int | None, seed: int, repeat: int = 1
) -> dict:
    """Time one reference-set size; returns the table rows and the summary figures."""
    rng = np.random.default_rng(seed)
    refs = random_descriptors(rng, n_ref, dim)
    queries = random_descriptors(rng, n_queries, dim)

    match(queries[:64], refs, layouts=("192",), workers=workers)  # warm-up: BLAS threads, first-touch pages

    def best_of(layouts: tuple[str, ...], n_workers: int | None) -> tuple[Clock, VPRMatches]:
        """The fastest of ``repeat`` runs (other load on the machine only ever slows a run down)."""
        runs = []
        for _ in range(repeat):
            with Clock() as clock:
                result = match(queries, refs, layouts=layouts, workers=n_workers)
            runs.append((clock.wall, clock, result))
        _, clock, result = min(runs, key=lambda r: r[0])
        return clock, result

    full, ours = best_of(("192",), workers)
    dist_only, _ = best_of(("distance",), workers)
    single, _ = best_of(("192",), 1)

    chunk_rows = DEFAULT_MAX_ELEMENTS // n_ref
    tracemalloc.start()
    match(queries[: 2 * chunk_rows], refs, layouts=("192",), workers=workers)
    traced_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()

    with Clock() as base:
        base_feats, stage = baseline(queries[:n_base], refs)
    mine = ours.features["192"][:n_base]
    worst = float((np.abs(base_feats - mine) / (1.0 + np.abs(base_feats))).max())

    def row(impl: str, queries_timed: int, wall: float, cpu: float | None = None) -> dict:
        return {"impl": impl, "queries": queries_timed, "wall": wall, "cpu": cpu}

    rows = [
        row("match, 192 features + distances", n_queries, full.wall, full.cpu),
        row("  distances + argmin only", n_queries, dist_only.wall, dist_only.cpu),
        row("  same, 1 worker thread", n_queries, single.wall, single.cpu),
        row("per-query baseline", n_base, base.wall, base.cpu),
        row("  distances, norm(refs - q)", n_base, stage["distances"]),
        row("  distances, BLAS GEMV instead", n_base, stage["gemv"]),
        row("  features (4 x 48)", n_base, stage["features"]),
    ]
    qps = n_queries / full.wall
    qps_base = n_base / (stage["distances"] + stage["features"])
    qps_base_gemv = n_base / (stage["gemv"] + stage["features"])
    return {
        "n_ref": n_ref,
        "rows": rows,
        "qps": qps,
        "ratio": qps / qps_base,
        "ratio_gemv": qps / qps_base_gemv,
        "traced_mib": traced_peak / 2**20,
        "agree": worst,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-ref", type=int, nargs="+", default=[4_000, 20_000], help="reference set sizes")
    parser.add_argument("--dim", type=int, default=4_096, help="descriptor dimension")
    parser.add_argument("--queries", type=int, default=None, help="queries timed with match (default by n_ref)")
    parser.add_argument("--baseline-queries", type=int, default=None, help="queries timed with the baseline")
    parser.add_argument("--workers", type=int, default=None, help="threads for match (default: all CPUs)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3, help="runs of each match timing; the fastest is shown")
    parser.add_argument("--quick", action="store_true", help="small smoke run (n_ref 1000, d 512)")
    args = parser.parse_args(argv)
    if args.quick:
        args.n_ref, args.dim = [1_000], 512
        args.queries = args.queries or 1_000
        args.baseline_queries = args.baseline_queries or 20

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"192-d monitor features incl. distances, random L2-normalised float32 descriptors, d = {args.dim}")
    print(
        f"CPUs available: {cpus}, match workers: {args.workers or cpus}, numpy {np.__version__}, load average "
        f"{os.getloadavg()[0]:.1f}"
    )
    header = f"{'n_ref':>7} {'implementation':<34}{'queries':>8}{'wall s':>8}{'queries/s':>11}{'ms/query':>10}"
    header += f"{'CPU ms/query':>14}"
    print(header)
    print("-" * len(header))
    summary = []
    for n_ref in args.n_ref:
        n_q = args.queries or (8_000 if n_ref <= 5_000 else 3_000)
        n_b = args.baseline_queries or (60 if n_ref <= 5_000 else 25)
        case = run_case(n_ref, args.dim, n_q, min(n_b, n_q), args.workers, args.seed, max(1, args.repeat))
        for r in case["rows"]:
            cpu = f"{1e3 * r['cpu'] / r['queries']:>14.3f}" if r["cpu"] is not None else ""
            print(
                f"{n_ref:>7} {r['impl']:<34}{r['queries']:>8}{r['wall']:>8.2f}{r['queries'] / r['wall']:>11.0f}"
                f"{1e3 * r['wall'] / r['queries']:>10.3f}{cpu}"
            )
        summary.append(case)
    print()
    print(f"{'n_ref':>7}{'speed-up':>10}{'vs GEMV baseline':>18}{'match peak MiB':>16}{'max rel diff':>14}")
    for case in summary:
        print(
            f"{case['n_ref']:>7}{case['ratio']:>9.1f}x{case['ratio_gemv']:>17.1f}x{case['traced_mib']:>16.0f}"
            f"{case['agree']:>14.1e}"
        )
    print(
        f"process peak RSS: {_max_rss_mib():.0f} MiB (includes the descriptor matrices); load average now "
        f"{os.getloadavg()[0]:.1f}"
    )
    first = summary[0]
    print(
        f"targets at n_ref = {first['n_ref']}: >= {TARGET_QPS:.0f} queries/s -> {first['qps']:.0f} "
        f"({'met' if first['qps'] >= TARGET_QPS else 'NOT met'}); >= {TARGET_RATIO:.0f}x -> {first['ratio']:.1f}x "
        f"({'met' if first['ratio'] >= TARGET_RATIO else 'NOT met'})"
    )
    if any(case["agree"] > 1e-3 for case in summary):
        raise SystemExit("bench_features: match and the per-query baseline disagree")


if __name__ == "__main__":
    main()
