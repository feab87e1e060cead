"""Factor-graph localizer speed and accuracy: ``python -m benchmarks.bench_graph [--quick]``.

Rows, each beside a baseline measured in the same run on the same synthetic log (10 Hz, 0.1 m per frame, curvy
route, drifting odometry, 25 % gross VPR outliers, a simulated monitor with recall 0.9 and precision 0.98;
``vprfuse.fusion.simulate_log``):

1. batch smoothing (``gated``) of 36,000 frames: METIS vs COLAMD ordering; dead-reckoning vs warm-start init;
   LM's default damping vs ``GraphConfig.diagonal_damping``;
2. batch smoothing of 100,000 frames: warm-start (the default) vs dead reckoning, both METIS; and diagonal damping;
3. causal per-frame latency over 36,000 frames: keyframe fixed-lag scheme vs plain per-frame iSAM2 (every frame a
   variable, ``update`` + ``calculateEstimatePose2`` each frame; on the first 10,000 frames, as it is slow);
4. ``soft`` as an inlier/outlier mixture vs sigma inflated by 1/p, and the other policies, on 3,000 frames.

Targets: 36,000 smoothed in <= 2 s, 100,000 without a crash, causal >= 1,000x real time at 10 Hz.

The ``gated`` rows' maximum error (hundreds of metres and more) is the Gaussian policy following the monitor's few
accepted wrong matches near the ends of the route, where ``simulate_log``'s outliers wrap round the reference and
land kilometres away; the mean error shows the rest of the log.
"""

from __future__ import annotations

import argparse
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig
from vprfuse.fusion.core.localize import localize as localize_policy
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.se2 import between
from vprfuse.fusion.evaluation.simulation import simulate_log


def synthetic_log(n: int, seed: int = 0) -> VPRObservations:
    """The benchmark log: 0.1 m per frame at 10 Hz, drifting odometry, 25 % gross outliers, monitor R 0.9 / P 0.98."""
    return simulate_log(n, step_m=0.1, outlier_fraction=0.25, odometry="drifting", monitor=(0.9, 0.98), seed=seed)


def localize(obs: VPRObservations, policy: str, mode: str, graph: GraphConfig) -> Estimate:
    return localize_policy(obs, policy, mode, LocalizerConfig(graph=graph))


def _err(est: Estimate, obs: VPRObservations) -> tuple[float, float]:
    assert obs.gt_xyyaw is not None
    e = np.linalg.norm(est.xyyaw[est.localized, :2] - obs.gt_xyyaw[est.localized, :2], axis=1)
    return float(e.mean()), float(e.max())


def _row(rows: list, what: str, est: Estimate, obs: VPRObservations, wall_s: float, note: str = "") -> None:
    mean, mx = _err(est, obs)
    rows.append((what, f"{wall_s:.2f}", f"{mean:.3f}", f"{mx:.2f}", str(est.info.get("iterations", "")), note))


def plain_isam2(obs: VPRObservations, n: int, cfg: GraphConfig, gate: str = "monitor") -> tuple[np.ndarray, int]:
    """Baseline causal scheme: every frame a variable, one iSAM2 update per frame.

    Returns the per-frame latency (s) and the number of frames processed (less than ``n`` where GTSAM threw).
    """
    accept = obs.verdicts[gate][:n]
    f0 = int(np.flatnonzero(accept)[0])
    p = gtsam.ISAM2Params()  # the same iSAM2 settings as the keyframe scheme
    p.setRelinearizeThreshold(cfg.relinearize_threshold)
    p.relinearizeSkip = cfg.relinearize_skip
    p.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(cfg.wildfire_threshold))
    isam = gtsam.ISAM2(p)
    odom, match = obs.odom_xyyaw, obs.match_xyyaw
    sig = LocalizerConfig().fix_sigma(obs)
    fix = gtsam.noiseModel.Isotropic.Sigma(2, sig)
    om = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.007, 0.006, 0.003]))
    lat = np.zeros(n - f0)
    est = gtsam.Pose2(*match[f0])
    for i in range(f0, n):
        t0 = time.perf_counter()
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if i == f0:
            s = cfg.anchor_position_sigma_m
            g.add(
                gtsam.PriorFactorPose2(
                    X(i), est, gtsam.noiseModel.Diagonal.Sigmas(np.array([s, s, cfg.heading_prior_sigma_rad]))
                )
            )
            v.insert(X(i), est)
        else:
            rel = gtsam.Pose2(*between(odom[i - 1], odom[i]))
            g.add(gtsam.BetweenFactorPose2(X(i - 1), X(i), rel, om))
            v.insert(X(i), est.compose(rel))
        if accept[i]:
            g.add(gtsam.PoseTranslationPrior2D(X(i), match[i, :2], fix))
        try:
            isam.update(g, v)
        except RuntimeError as exc:  # GTSAM's IndeterminantLinearSystem under wild Gaussian fixes
            print(f"plain iSAM2 ({gate}) failed at frame {i}: {str(exc).strip().splitlines()[0]}")
            return lat[: i - f0], i
        est = isam.calculateEstimatePose2(X(i))
        lat[i - f0] = time.perf_counter() - t0
    return lat, n


def _table(title: str, header: tuple[str, ...], rows: list) -> None:
    print(f"\n### {title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(r) + " |")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller logs (smoke run)")
    args = ap.parse_args(argv)
    n36, n100, n_plain = (6000, 12000, 2000) if args.quick else (36000, 100000, 10000)
    none = GraphConfig(position_sigma="none")

    # 1. batch smoothing, 36k
    obs = synthetic_log(n36, seed=1)
    rows: list = []
    for label, cfg, note in [
        ("METIS, auto init (warm start)", none, "default"),
        ("METIS, dead-reckoning init", GraphConfig(position_sigma="none", init="dead_reckoning"), "baseline"),
        ("COLAMD, auto init", GraphConfig(position_sigma="none", ordering="COLAMD"), "baseline"),
        ("METIS, auto init, sampled sigma", GraphConfig(), "with 256 marginals"),
        ("METIS, auto init, diagonal damping", GraphConfig(position_sigma="none", diagonal_damping=True), "option"),
    ]:
        t0 = time.perf_counter()
        est = localize(obs, "gated", "smooth", cfg)
        _row(rows, label, est, obs, time.perf_counter() - t0, note)
    t0 = time.perf_counter()
    est = localize(obs, "ungated", "smooth", none)
    _row(rows, "METIS, auto init, ungated (every frame a fix)", est, obs, time.perf_counter() - t0, "accuracy ref")
    _table(
        f"Batch smoothing, {n36:,} frames ({n36 / 10 / 60:.0f} min at 10 Hz), policy gated",
        ("run", "wall s", "mean err m", "max err m", "LM iters", "note"),
        rows,
    )

    # 2. batch smoothing, 100k
    obs100 = synthetic_log(n100, seed=2)
    rows = []
    for label, cfg in [
        ("METIS, warm start (default)", none),
        ("METIS, dead-reckoning init", GraphConfig(position_sigma="none", init="dead_reckoning")),
        ("METIS, warm start, diagonal damping", GraphConfig(position_sigma="none", diagonal_damping=True)),
    ]:
        t0 = time.perf_counter()
        est = localize(obs100, "gated", "smooth", cfg)
        _row(rows, label, est, obs100, time.perf_counter() - t0, f"init {est.info['init_s']:.2f} s")
    _table(
        f"Batch smoothing, {n100:,} frames, policy gated (COLAMD not run: it overflows the stack near 100k)",
        ("run", "wall s", "mean err m", "max err m", "LM iters", "note"),
        rows,
    )

    # 3. causal latency
    rows = []
    t0 = time.perf_counter()
    est = localize(obs, "gated", "causal", none)
    wall = time.perf_counter() - t0
    lat = est.info["frame_latency_s"] * 1e3
    mean, mx = _err(est, obs)
    rt = (n36 / 10.0) / wall
    rows.append(
        (
            "keyframe fixed-lag (default), no sigma",
            f"{wall:.2f}",
            f"{lat.mean():.3f}",
            f"{np.percentile(lat, 99):.3f}",
            f"{rt:,.0f}x",
            f"{mean:.3f} / {mx:.2f}",
        )
    )
    for iv in (0.2, 0.5):
        t0 = time.perf_counter()
        e2 = localize(obs, "gated", "causal", GraphConfig(position_sigma="none", causal_update_interval_s=iv))
        wall = time.perf_counter() - t0
        lat = e2.info["frame_latency_s"] * 1e3
        mean, mx = _err(e2, obs)
        rows.append(
            (
                f"keyframe fixed-lag, optimiser at most every {iv} s",
                f"{wall:.2f}",
                f"{lat.mean():.3f}",
                f"{np.percentile(lat, 99):.3f}",
                f"{(n36 / 10.0) / wall:,.0f}x",
                f"{mean:.3f} / {mx:.2f}",
            )
        )
    t0 = time.perf_counter()
    est = localize(obs, "gated", "causal", GraphConfig())
    wall = time.perf_counter() - t0
    lat = est.info["frame_latency_s"] * 1e3
    rows.append(
        (
            "keyframe fixed-lag, with marginal sigma",
            f"{wall:.2f}",
            f"{lat.mean():.3f}",
            f"{np.percentile(lat, 99):.3f}",
            f"{(n36 / 10.0) / wall:,.0f}x",
            "",
        )
    )
    for gate in ("monitor", "oracle"):
        t0 = time.perf_counter()
        plat, done = plain_isam2(obs, n_plain, GraphConfig(), gate)
        wall = time.perf_counter() - t0
        plat = plat * 1e3
        rows.append(
            (
                f"plain per-frame iSAM2, gate {gate} (first {n_plain:,} frames)",
                f"{wall:.2f}",
                f"{plat.mean():.3f}" if len(plat) else "-",
                f"{np.percentile(plat, 99):.3f}" if len(plat) else "-",
                f"{(done / 10.0) / wall:,.0f}x",
                "baseline" if done == n_plain else f"GTSAM threw at frame {done}",
            )
        )
    _table(
        f"Causal, {n36:,} frames at 10 Hz, policy gated ({est.info['n_keyframes']:,} accepted fixes = keyframes)",
        ("scheme", "wall s", "mean ms/frame", "p99 ms/frame", "x real time", "mean / max err m"),
        rows,
    )

    # 4. policies on 3,000 frames
    small = synthetic_log(3000, seed=3)
    rows = []
    for pol, mode in [
        ("ungated", "smooth"),
        ("gated", "smooth"),
        ("oracle", "smooth"),
        ("soft", "smooth"),
        ("soft:inflate", "smooth"),
        ("robust:cauchy", "smooth"),
        ("robust:dcs", "smooth"),
        ("gated+cauchy", "smooth"),
        ("gnc", "smooth"),
        ("gated+gnc", "smooth"),
        ("gated", "causal"),
        ("gated+cauchy", "causal"),
        ("soft", "causal"),
        ("soft:inflate", "causal"),
        ("hoq", "causal"),
    ]:
        t0 = time.perf_counter()
        est = localize(small, pol, mode, none)
        wall = time.perf_counter() - t0
        mean, mx = _err(est, small)
        rows.append((pol, mode, f"{wall:.2f}", f"{mean:.3f}", f"{mx:.2f}", f"{est.localized.mean():.3f}"))
    _table(
        "Policies, 3,000 frames (soft: mixture vs 1/p inflation)",
        ("policy", "mode", "wall s", "mean err m", "max err m", "localized"),
        rows,
    )


if __name__ == "__main__":
    main()
