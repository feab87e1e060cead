"""Speed and accuracy of the gated EKF (vprfuse.fusion.core.kalman) on a 36,000-frame synthetic log.

Run ``python -m benchmarks.bench_kalman``. Prints two tables:

* speed: frames/s of the forward filter and of filter + RTS, with filterpy's ``ExtendedKalmanFilter.update``
  (the default) beside the same update written in numpy (the baseline, measured in the same run);
* accuracy: mean / max position error of each policy, filtered and smoothed, beside filterpy's own
  ``KalmanFilter.rts_smoother`` run on the same forward pass (it recomputes the prior as F·x and drops the odometry,
  ``docs/libraries.md`` §5).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from filterpy.kalman import KalmanFilter

from vprfuse.fusion.core.config import EKFConfig, LocalizerConfig, OdometryNoise
from vprfuse.fusion.core.kalman import motion_jacobians
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.se2 import increments as odometry_increments
from vprfuse.fusion.evaluation.simulation import ODOMETRY_PRESETS, simulate_log

STEP_M = 0.5
SIM_SIGMA = ODOMETRY_PRESETS["constant"].sigma0  # per-step odometry noise of docs/libraries.md §3.3 (m, m, rad)


def make_log(n: int, seed: int = 0) -> VPRObservations:
    """0.5 m steps, constant per-step odometry noise, 25 % gross outliers, monitor R 0.90 / P 0.95 (as the tests)."""
    return simulate_log(n, step_m=STEP_M, outlier_fraction=0.25, odometry="constant", monitor=(0.9, 0.95), seed=seed)


def _errors(xy: np.ndarray, obs: VPRObservations, mask: np.ndarray) -> tuple[float, float]:
    e = np.linalg.norm(xy[mask, :2] - obs.gt_xyyaw[mask, :2], axis=1)
    return float(e.mean()), float(e.max())


def filterpy_rts(est: Estimate, obs: VPRObservations) -> np.ndarray:
    """filterpy's KalmanFilter.rts_smoother on our forward pass (Jacobians as F, the odometry noise as Q)."""
    k0 = est.info["init_frame"]
    u = odometry_increments(obs.odom_xyyaw)
    m = len(obs) - k0
    Fs = np.repeat(np.eye(3)[None], m, axis=0)
    Qs = np.zeros((m, 3, 3))
    for j in range(1, m):
        k = k0 + j
        _, Fs[j], G = motion_jacobians(est.xyyaw[k - 1], u[k - 1])
        Qs[j] = G @ np.diag(np.asarray(SIM_SIGMA) ** 2) @ G.T
    kf = KalmanFilter(dim_x=3, dim_z=2)
    xs, _, _, _ = kf.rts_smoother(est.xyyaw[k0:].copy(), est.info["covariance"][k0:], Fs, Qs)
    out = np.full_like(est.xyyaw, np.nan)
    out[k0:] = xs
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=36_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    obs = make_log(args.frames)
    cfg = LocalizerConfig(odometry=OdometryNoise(sigma0=SIM_SIGMA, sigma_per_m=(0.0, 0.0, 0.0)))
    cfg_np = dataclasses.replace(cfg, ekf=EKFConfig(update_backend="numpy"))

    print(f"EKF speed, {args.frames} frames (one VPR match per frame), best of {args.repeats}, backends interleaved")
    print("| policy         | pass       | updates | filterpy update s | frames/s | numpy update s | frames/s |"
          " filterpy/numpy | RTS part s |")  # fmt: skip
    print("|----------------|------------|---------|-------------------|----------|----------------|----------|"
          "----------------|------------|")  # fmt: skip
    for policy in ("ekf-gated+chi2", "ekf-ungated"):
        for smooth in (False, True):
            best = {"filterpy": np.inf, "numpy": np.inf}
            rts_s = np.inf
            for _ in range(args.repeats):
                for name, c in (("filterpy", cfg), ("numpy", cfg_np)):
                    t0 = time.perf_counter()
                    est = localize(obs, policy + "+rts" if smooth else policy, "smooth" if smooth else "causal", c)
                    best[name] = min(best[name], time.perf_counter() - t0)
                    rts_s = min(rts_s, est.info["smooth_s"])
            kind = "filter+RTS" if smooth else "filter"
            fp, nu = best["filterpy"], best["numpy"]
            print(
                f"| {policy:14s} | {kind:10s} | {est.info['n_updates']:7d} | {fp:17.3f} | {args.frames / fp:8.0f} |"
                f" {nu:14.3f} | {args.frames / nu:8.0f} | {fp / nu:14.2f} | {rts_s if smooth else 0.0:10.3f} |"
            )

    print(f"\nPosition error, m (mean / max), {args.frames} frames, 25 % gross outliers, monitor R 0.90 / P 0.95")
    print(f"| {'policy':16s} | {'filter mean':>11s} | {'filter max':>10s} | {'RTS mean':>8s} | {'RTS max':>8s} |"
          f" {'filterpy RTS mean':>17s} | {'updates':>7s} |")  # fmt: skip
    print(f"|{'-' * 18}|{'-' * 13}|{'-' * 12}|{'-' * 10}|{'-' * 10}|{'-' * 19}|{'-' * 9}|")
    for policy in ("ekf-ungated", "ekf-gated", "ekf-chi2", "ekf-gated+chi2", "ekf-oracle"):
        f = localize(obs, policy, "causal", cfg_np)
        s = localize(obs, policy + "+rts", "smooth", cfg_np)
        fm, fx = _errors(f.xyyaw, obs, f.localized)
        sm, sx = _errors(s.xyyaw, obs, s.localized)
        pm, _ = _errors(filterpy_rts(f, obs), obs, f.localized)
        n_up = f.info["n_updates"]
        print(f"| {policy:16s} | {fm:11.3f} | {fx:10.2f} | {sm:8.3f} | {sx:8.2f} | {pm:17.2f} | {n_up:7d} |")
    # dead reckoning from the true first pose, for scale
    dyaw = obs.gt_xyyaw[0, 2] - obs.odom_xyyaw[0, 2]
    c, sn = np.cos(dyaw), np.sin(dyaw)
    rel = obs.odom_xyyaw[:, :2] - obs.odom_xyyaw[0, :2]
    dr = obs.gt_xyyaw[0, :2] + rel @ np.array([[c, sn], [-sn, c]])
    dm, dx = _errors(dr, obs, np.ones(len(obs), dtype=bool))
    print(f"| {'dead reckoning':16s} | {dm:11.3f} | {dx:10.2f} | {'':8s} | {'':8s} | {'':17s} | {0:7d} |")


if __name__ == "__main__":
    main()
