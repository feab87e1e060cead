"""Topometric filter speed beside the graph policies on the same log: ``python -m benchmarks.bench_topo [--quick]``.

The log: one hour at 10 Hz (36,000 frames) along a 3.6 km curvy route taught by 4,000 reference frames, wheel
odometry with 1.5 % scale error and heading drift, and for every frame the 256 nearest references of a simulated
VPR front end in which 30 % of the best matches are in tolerance (the rest point at aliased places) and a simulated
monitor whose probability ranks them (in-tolerance matches mostly high). Every policy runs on the same
observations; the table gives wall time, the multiple of real time (3,600 s / wall) and the along-track error.

Target (issue 13): ``topo`` >= 1,000x real time, causal and smooth.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from benchmarks.timing import best_of
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.observations import MatchCandidates, VPRObservations
from vprfuse.fusion.core.se2 import between
from vprfuse.fusion.evaluation.compare import markdown_table
from vprfuse.fusion.evaluation.metrics import evaluate


def route_log(
    n_frames: int = 36_000, n_ref: int = 4_000, k: int = 256, inlier: float = 0.3, seed: int = 0
) -> VPRObservations:
    """The benchmark log (module docstring), vectorised; ``n_frames`` at 10 Hz and 1 m/s."""
    rng = np.random.default_rng(seed)
    length = 0.1 * n_frames
    s_ref = np.linspace(0.0, length, n_ref)
    fine = np.linspace(0.0, length, 20 * n_ref)
    yaw_f = 0.9 * np.sin(fine / 60.0) + 0.5 * np.sin(fine / 23.0)
    xy_f = np.concatenate(
        [[[0.0, 0.0]], np.cumsum(np.diff(fine)[:, None] * np.c_[np.cos(yaw_f), np.sin(yaw_f)][1:], 0)]
    )

    def at(s: np.ndarray) -> np.ndarray:
        return np.column_stack(
            [np.interp(s, fine, xy_f[:, 0]), np.interp(s, fine, xy_f[:, 1]), np.interp(s, fine, yaw_f)]
        )

    ref = at(s_ref)
    s_q = np.clip(0.1 * np.arange(n_frames) + 0.05, 0, length)
    gt = at(s_q)
    inc = between(gt[:-1], gt[1:])
    d = np.hypot(inc[:, 0], inc[:, 1])
    dx = inc[:, 0] * 1.015 + rng.normal(0, 0.02 * d)
    dth = inc[:, 2] + 0.002 * d + rng.normal(0, 0.002 * np.sqrt(d))
    th = np.concatenate([[0.0], np.cumsum(dth)])
    ox = np.concatenate([[0.0], np.cumsum(np.cos(th[:-1]) * dx - np.sin(th[:-1]) * inc[:, 1])])
    oy = np.concatenate([[0.0], np.cumsum(np.sin(th[:-1]) * dx + np.cos(th[:-1]) * inc[:, 1])])
    odom = np.column_stack([ox, oy, np.angle(np.exp(1j * th))])
    true = np.clip(np.searchsorted(s_ref, s_q), 0, n_ref - 1)
    # candidates: random places, with the true place and its neighbours at rank r (0 where the best match is right)
    rows = np.arange(n_frames)
    good = rng.random(n_frames) < inlier
    cand = rng.integers(0, n_ref, (n_frames, k))
    rank = np.where(good, 0, rng.integers(1, 48, n_frames))
    for o, off in enumerate((0, 1, -1, 2, -2)):
        cand[rows, rank + o] = np.clip(true + off, 0, n_ref - 1)
    dist = np.sort(rng.uniform(0.45, 0.60, (n_frames, k)), axis=1).astype(np.float32)
    match = cand[:, 0]
    label = np.abs(s_ref[match] - s_ref[true]) <= 1.0
    prob = np.clip(np.where(label, rng.beta(4, 2, n_frames), rng.beta(2, 4, n_frames)), 0, 1)
    return VPRObservations(
        times_s=0.1 * np.arange(n_frames),
        odom_xyyaw=odom,
        match_index=match,
        match_distance=dist[:, 0].astype(np.float64),
        ref_xyyaw=ref,
        tolerance_m=1.0,
        probability=prob,
        verdicts={"monitor": prob >= 0.5, "oracle": label},
        gt_xyyaw=gt,
        candidates=MatchCandidates(cand, dist, np.full(n_frames, 0.65, dtype=np.float32)),
    )


#: (policy, mode) rows: the topometric policies and the graph and filter baselines on the same log.
ROWS = (
    ("topo", "causal"),
    ("topo", "smooth"),
    ("topo+graph", "causal"),
    ("topo+graph", "smooth"),
    ("gated+cauchy", "causal"),
    ("gated+cauchy", "smooth"),
    ("ekf-gated+chi2", "causal"),
    ("hoq", "causal"),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="a 3,000-frame log, one repeat (a smoke run)")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    logging.getLogger("vprfuse").setLevel(logging.ERROR)  # solver recoveries on gated logs are expected here
    n = 3_000 if args.quick else 36_000
    n_ref = 400 if args.quick else 4_000
    repeats = 1 if args.quick else args.repeats
    obs = route_log(n, n_ref)
    duration = float(obs.times_s[-1] - obs.times_s[0])
    print(
        f"log: {n} frames ({duration:.0f} s at 10 Hz), {n_ref} references, {obs.candidates.k} candidates/frame, "
        f"{obs.verdicts['oracle'].mean():.0%} of best matches in tolerance"
    )
    rows = {}
    for policy, mode in ROWS:
        box = {}

        def run(policy=policy, mode=mode, box=box):
            box["est"] = localize(obs, policy, mode)

        wall = best_of(run, repeats)
        m = evaluate(box["est"], obs, along_track="polyline")
        rows[f"{policy} {mode}"] = {
            "wall_s": wall,
            "x_real_time": duration / wall,
            "along_track_mean_m": m["along_track_mean_m"],
            "along_track_max_m": m["along_track_max_m"],
        }
        print(f"  {policy} {mode}: {wall:.2f} s", flush=True)
    print(markdown_table(rows, ("wall_s", "x_real_time", "along_track_mean_m", "along_track_max_m"), key="policy"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
