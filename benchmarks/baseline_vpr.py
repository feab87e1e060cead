"""Baseline VPR in-tolerance rates of the classic descriptors on the synthetic worlds and on Nordland.

``python -m benchmarks.baseline_vpr [--seeds 3] [--presets office,campus] [--no-nordland]``

For every preset x condition x descriptor: the share of queries whose best match (arg-min Euclidean distance) is
within tolerance, with docs/paper.md §2 labels (reference-to-reference error ``||xy_ref[t] - xy_ref[m]|| <= tol``,
``t`` the reference nearest the query's ground truth), averaged over seeds, and how the failures look (share that
are gross, > 5 x tolerance, and their median error). Targets (docs/paper.md §9.3, learned descriptors on the real
data): ~90 % normal, ~45-75 % adverse. On Nordland (summer reference, winter query) the same rate, and R@1 with
±1 frame by index, to
compare with ``../shared/README.md`` (SAD 0.11, HOG 0.30).

The labels are computed here with numpy: ``datasets`` must not import ``integrity``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vprfuse.datasets.descriptors import get_descriptor
from vprfuse.datasets.synthetic import CONDITIONS, PRESETS, TraversePair, make_pair
from vprfuse.errors import VprfuseError

DESCRIPTORS = ("sad", "hog")


def best_match(query_desc: np.ndarray, ref_desc: np.ndarray) -> np.ndarray:
    """Arg-min Euclidean distance per query (unit-norm descriptors: ``||a-b||^2 = 2 - 2 a.b``), shape (Nq,)."""
    d2 = 2.0 - 2.0 * (query_desc.astype(np.float64) @ ref_desc.astype(np.float64).T)
    return np.argmin(d2, axis=1)


def reference_error_m(pair: TraversePair, match_index: np.ndarray) -> np.ndarray:
    """docs/paper.md §2 error ``||xy_ref[t] - xy_ref[m]||`` per query, metres, shape (Nq,)."""
    rxy = pair.reference.gt_xyyaw[:, :2]
    qxy = pair.query.gt_xyyaw[:, :2]
    # Nearest reference to each query's ground truth, in chunks to bound memory.
    t = np.empty(len(qxy), dtype=np.int64)
    for s in range(0, len(qxy), 2048):
        d = ((qxy[s : s + 2048, None, :] - rxy[None, :, :]) ** 2).sum(-1)
        t[s : s + 2048] = np.argmin(d, axis=1)
    return np.linalg.norm(rxy[t] - rxy[match_index], axis=1)


def evaluate(pair: TraversePair, descriptor: str) -> dict[str, float]:
    desc = get_descriptor(descriptor)
    m = best_match(desc.compute(pair.query.images), desc.compute(pair.reference.images))
    err = reference_error_m(pair, m)
    ok = err <= pair.tolerance_m
    bad = err[~ok]
    return {
        "rate": float(ok.mean()),
        "gross": float(np.mean(bad > 5 * pair.tolerance_m)) if len(bad) else float("nan"),
        "median_fail_m": float(np.median(bad)) if len(bad) else float("nan"),
        "match_index": m,
    }


def synthetic_table(presets: list[str], seeds: list[int]) -> list[str]:
    head = (
        f"| preset | condition | descriptor | in-tolerance % (mean ± sd over {len(seeds)} seeds) | per seed | "
        "gross failures % | median failure m | queries | generate s |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for preset in presets:
        for condition in CONDITIONS:
            results: dict[str, list[dict[str, float]]] = {d: [] for d in DESCRIPTORS}
            n_q, gen_s = [], []
            for seed in seeds:
                t0 = time.perf_counter()
                pair = make_pair(preset, condition, seed)
                gen_s.append(time.perf_counter() - t0)
                n_q.append(len(pair.query))
                for d in DESCRIPTORS:
                    results[d].append(evaluate(pair, d))
            for d in DESCRIPTORS:
                rates = np.array([r["rate"] for r in results[d]]) * 100
                lines.append(
                    f"| {preset} | {condition} | {d} | {rates.mean():.1f} ± {rates.std():.1f} | "
                    f"{' / '.join(f'{x:.1f}' for x in rates)} | "
                    f"{100 * np.nanmean([r['gross'] for r in results[d]]):.0f} | "
                    f"{np.nanmedian([r['median_fail_m'] for r in results[d]]):.1f} | {int(np.mean(n_q))} | "
                    f"{np.mean(gen_s):.1f} |"
                )
    return lines


def nordland_table() -> list[str]:
    from vprfuse.datasets.public import load_nordland_pair

    try:
        pair = load_nordland_pair()
    except VprfuseError as exc:
        return [f"Nordland skipped: {exc}"]
    lines = [
        f"Nordland, summer reference / winter query, {len(pair.query)} places, spacing 1 m, tolerance "
        f"{pair.tolerance_m:g} m (±1 frame)",
        "",
        "| descriptor | in-tolerance % (docs/paper.md §2 labels) | R@1 ±1 frame | README R@1 |",
        "|---|---|---|---|",
    ]
    readme = {"sad": 0.11, "hog": 0.30}
    for d in DESCRIPTORS:
        r = evaluate(pair, d)
        r1 = float(np.mean(np.abs(r["match_index"] - np.arange(len(pair.query))) <= 1))
        lines.append(f"| {d} | {100 * r['rate']:.1f} | {r1:.3f} | {readme[d]:.2f} |")
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="number of seeds (0..n-1) per preset and condition")
    ap.add_argument("--presets", default=",".join(PRESETS), help="comma-separated presets")
    ap.add_argument("--no-nordland", action="store_true", help="skip the Nordland rows")
    args = ap.parse_args(argv)
    presets = [p for p in args.presets.split(",") if p]
    t0 = time.perf_counter()
    print("\n".join(synthetic_table(presets, list(range(args.seeds)))))
    if not args.no_nordland:
        print()
        print("\n".join(nordland_table()))
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
