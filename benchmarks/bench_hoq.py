"""Speed of the vectorised HoQ reference localizer beside the frame-by-frame loop, on 36,000 query frames.

Run ``python -m benchmarks.bench_hoq``. The loop is timed on a prefix of the frames (it is O(N · n_ref)) and scaled
per frame; both are checked to agree on that prefix. The loop scans the whole odometer and reference for every frame,
so its per-frame cost on the full 36,000 frames would be higher still: the scaled figure flatters the baseline.
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.timing import best_of
from vprfuse.fusion.core.hoq import hoq_reference, hoq_reference_loop


def make_case(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    """A 10 Hz, ≈0.5 m/s query of ``n`` frames against a reference of ``n`` frames; 60 % of matches accepted."""
    rng = np.random.default_rng(seed)
    w = np.concatenate([[0.0], np.cumsum(rng.uniform(0.03, 0.07, n - 1))])
    s_ref = np.concatenate([[0.0], np.cumsum(rng.uniform(0.03, 0.07, n - 1))])
    truth = np.clip(np.searchsorted(s_ref, w), 0, n - 1)
    wrong = rng.random(n) < 0.2
    m = np.where(wrong, rng.integers(0, n, n), truth)
    d = np.where(wrong, rng.uniform(0.3, 1.2, n), rng.uniform(0.2, 0.9, n))
    a = rng.random(n) < 0.6
    return w, m, d, a, s_ref


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=36_000)
    parser.add_argument("--loop-frames", type=int, default=2_000, help="prefix timed with the loop implementation")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    w, m, d, a, s_ref = make_case(args.frames)
    k = min(args.loop_frames, args.frames)
    fast = hoq_reference(w, m, d, a, s_ref)
    slow = hoq_reference_loop(w[:k], m[:k], d[:k], a[:k], s_ref)
    if not np.array_equal(fast[:k], slow):
        raise SystemExit("bench_hoq: vectorised and loop implementations disagree")

    t_fast = best_of(lambda: hoq_reference(w, m, d, a, s_ref), args.repeats)
    t_loop = best_of(lambda: hoq_reference_loop(w[:k], m[:k], d[:k], a[:k], s_ref), 1)
    fps_fast = args.frames / t_fast
    fps_loop = k / t_loop
    print(f"HoQ reference, N = {args.frames} query frames, n_ref = {args.frames}, history 1.5 m, start 10 m")
    print(f"{'implementation':<28}{'frames timed':>14}{'time s':>12}{'frames/s':>14}{'36k frames s':>15}")
    for name, frames, t, fps in (
        ("hoq_reference (vectorised)", args.frames, t_fast, fps_fast),
        ("hoq_reference_loop (base)", k, t_loop, fps_loop),
    ):
        print(f"{name:<28}{frames:>14d}{t:>12.4f}{fps:>14.0f}{36_000 / fps:>15.3f}")
    print(f"speed-up (frames/s ratio): {fps_fast / fps_loop:.0f}x; estimates made on {int((fast >= 0).sum())} frames")


if __name__ == "__main__":
    main()
