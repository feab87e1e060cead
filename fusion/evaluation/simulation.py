"""Seeded synthetic VPR logs for tests and benchmarks: :func:`simulate_log`, and :func:`simulate_route_log` with
each frame's nearest-reference candidates (what the topometric policies read).

A log is a query drive along a reference route: drifting wheel odometry, one VPR match per frame (some of them
gross aliasing outliers) and the verdicts of simulated monitors, packed as :class:`VPRObservations`. It imitates
the VPR-like simulation of docs/libraries.md §3.3. Everything is vectorised (no loop over frames, so logs of
100,000 frames are cheap) and a seed fixes every number.

Geometry: the reference is one pose per ``step_m`` along a smooth curvy route whose heading stays within
±1.4 rad of the x axis (so it never crosses itself). The query drives 0.05 m to the left of it at a slowly varying
speed: frame ``i`` sits at arc length ``step_m (i + 0.45 sin(2 pi i / 50))``, so its offset from the nearest
reference place sweeps ±0.45 ``step_m`` and the quantisation error of a correct match averages to zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vprfuse.datasets.synthetic import dead_reckon
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.observations import MatchCandidates, VPRObservations

__all__ = ["ODOMETRY_PRESETS", "SimulatedOdometry", "simulate_log", "simulate_route_log"]

#: Outliers match a reference place this far along the route (metres, either direction, wrapping round the
#: reference): 20-400 places at 0.5 m steps, the same in metres at any step ...
OUTLIER_ALONG_M = (10.0, 200.0)
#: ... and at least this far (metres, straight line) from the true place.
OUTLIER_MIN_M = 10.0
#: Match distance: uniform on these ranges for correct and for wrong matches (they overlap, as real ones do).
DISTANCE_IN, DISTANCE_OUT = (0.3, 0.6), (0.45, 0.8)
#: The distance-threshold gates ``np`` (precise) and ``nr`` (permissive): accept ``distance <= threshold``.
NP_THRESHOLD, NR_THRESHOLD = 0.45, 0.55
#: The ``svm`` gate: a noisier simulated monitor, (recall, precision).
SVM_RATES = (0.8, 0.9)

_LATERAL_M = 0.05
_SPEED_AMPLITUDE, _SPEED_PERIOD = 0.45, 50.0
_ODOM_ORIGIN = (5.0, -3.0, 1.0)  # the odometry frame differs from the map frame
_EXTRA_PLACES = 20  # the reference extends this far beyond the query's end


@dataclass(frozen=True)
class SimulatedOdometry:
    """True error of the simulated wheel odometry, per step in the frame of the step's start pose.

    Each step's true increment ``(dx, dy, dyaw)`` (length ``d`` metres) is measured as
    ``dx (1 + scale_error) + n_x``, ``dy + n_y``, ``dyaw + yaw_bias_rad_per_m d + n_yaw`` with independent
    ``n ~ N(0, (sigma0 + sigma_per_m d)^2)`` per axis: the form of :class:`~vprfuse.fusion.core.noise.OdometryNoise`,
    so a localizer given the same sigmas has the true noise model.

    Parameters
    ----------
    sigma0 : tuple of 3 float
        Per-step noise floor (x m, y m, yaw rad).
    sigma_per_m : tuple of 3 float
        Noise added per metre of the step (m/m, m/m, rad/m).
    scale_error : float
        Relative error of the forward distance (0.01 = 1 % long).
    yaw_bias_rad_per_m : float
        Heading bias per metre driven, rad/m.
    """

    sigma0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigma_per_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale_error: float = 0.0
    yaw_bias_rad_per_m: float = 0.0


#: ``"drifting"``: distance-scaled noise with a 1 % scale error and a 0.002 rad/m heading bias (real wheel
#: odometry; the localizer's default noise model does not know the bias). ``"constant"``: the constant per-step
#: noise of docs/libraries.md §3.3, (0.01 m, 0.005 m, 0.004 rad), unbiased.
ODOMETRY_PRESETS: dict[str, SimulatedOdometry] = {
    "drifting": SimulatedOdometry((0.002, 0.001, 0.0005), (0.02, 0.01, 0.01), 0.01, 0.002),
    "constant": SimulatedOdometry((0.01, 0.005, 0.004)),
}


def simulate_log(
    n_frames: int,
    step_m: float = 0.25,
    outlier_fraction: float = 0.25,
    *,
    odometry: str | SimulatedOdometry = "drifting",
    monitor: tuple[float, float] = (0.9, 0.98),
    tolerance_m: float = 1.0,
    rate_hz: float = 10.0,
    seed: int = 0,
) -> VPRObservations:
    """A seeded synthetic VPR log: route, drifting odometry, VPR matches with gross outliers, monitor verdicts.

    Matches: each frame's true place (the reference pose nearest its ground truth) or, for a random
    ``outlier_fraction`` of frames exactly (rounded), an aliasing outlier: a place ``OUTLIER_ALONG_M`` (10-200 m)
    along the route from the true place and at least ``OUTLIER_MIN_M`` (10 m) from it in a straight line. Labels
    are the paper's (docs/paper.md §2: reference-to-reference error ``<= tolerance_m``), so with
    ``tolerance_m < 10`` an outlier is exactly an out-of-tolerance match.

    Verdicts: ``"monitor"`` accepts ``round(recall n_in)`` randomly chosen inliers and as many outliers as give
    ``precision`` (rounded; all outliers when there are too few); ``"svm"`` the same with ``SVM_RATES``;
    ``"oracle"`` the labels; ``"np"`` / ``"nr"`` the distance thresholds ``NP_THRESHOLD`` / ``NR_THRESHOLD``.
    ``probability`` is the monitor's: uniform on [0.5, 1) where it accepts, on [0, 0.5) where it rejects.
    ``match_distance`` is uniform on ``DISTANCE_IN`` for inliers and ``DISTANCE_OUT`` for outliers.

    Parameters
    ----------
    n_frames : int
        Query frames, >= 1.
    step_m : float
        Spacing of the reference places and the query's mean step, metres.
    outlier_fraction : float
        Share of frames matched to a wrong place, in [0, 1].
    odometry : {"drifting", "constant"} or SimulatedOdometry
        The odometry's true error (``ODOMETRY_PRESETS``).
    monitor : (float, float)
        The simulated monitor's recall and precision, each in (0, 1].
    tolerance_m : float
        In-tolerance radius of the labels, metres.
    rate_hz : float
        Frame rate; ``times_s = arange(n_frames) / rate_hz``.
    seed : int
        Seeds every random draw: the same arguments give the same log.

    Returns
    -------
    VPRObservations
        With ``gt_xyyaw``, ``probability`` and the verdicts above; ``metadata["outlier"]`` marks the outlier
        frames, shape (n_frames,).
    """
    odo = _check(n_frames, step_m, outlier_fraction, odometry, monitor, tolerance_m, rate_hz)
    rng = np.random.default_rng(seed)
    n = int(n_frames)
    ref, gt, true_idx = _route(n, float(step_m))
    odom = _odometry(gt, odo, rng)

    outlier = np.zeros(n, dtype=bool)
    outlier[rng.permutation(n)[: int(round(outlier_fraction * n))]] = True
    match = true_idx.copy()
    match[outlier] = _outlier_places(ref, true_idx[outlier], float(step_m), rng)
    label = np.hypot(*(ref[match, :2] - ref[true_idx, :2]).T) <= tolerance_m

    dist = np.where(label, rng.uniform(*DISTANCE_IN, n), rng.uniform(*DISTANCE_OUT, n))
    accept = _simulated_monitor(label, *monitor, rng)
    prob = np.where(accept, rng.uniform(0.5, 1.0, n), rng.uniform(0.0, 0.5, n))
    verdicts = {
        "monitor": accept,
        "oracle": label,
        "svm": _simulated_monitor(label, *SVM_RATES, rng),
        "np": dist <= NP_THRESHOLD,
        "nr": dist <= NR_THRESHOLD,
    }
    return VPRObservations(
        times_s=np.arange(n) / float(rate_hz),
        odom_xyyaw=odom,
        match_index=match,
        match_distance=dist,
        ref_xyyaw=ref,
        tolerance_m=float(tolerance_m),
        probability=prob,
        verdicts=verdicts,
        gt_xyyaw=gt,
        metadata={"synthetic": True, "generator": "simulate_log", "seed": seed, "outlier": outlier},
    )


def simulate_route_log(
    n_frames: int = 36_000,
    n_ref: int = 4_000,
    k: int = 256,
    inlier: float = 0.3,
    seed: int = 0,
    lateral_m: float = 0.0,
    detour: tuple[float, float] | None = None,
    odometry: str | SimulatedOdometry = "drifting",
) -> VPRObservations:
    """A long route log for the topometric policies: ``n_frames`` at 10 Hz and 1 m/s along the route of
    :func:`simulate_log`, taught by ``n_ref`` evenly spaced reference frames (so frames and references need not
    coincide), and per frame the ``k`` candidate references of a simulated VPR front end
    (:class:`~vprfuse.fusion.core.observations.MatchCandidates`).

    A share ``inlier`` of best matches is the true place (the reference nearest the frame); the others point at a
    random place, with the true place and its neighbours still among the first 48 candidates (or ``k - 4``).
    Tolerance 1 m. The monitor's probability is Beta(4, 2) for in-tolerance best matches and Beta(2, 4) for the
    rest; ``"monitor"`` accepts p >= 0.5.

    ``lateral_m`` drives the query that far left of the reference line (the images still recognise the place);
    ``detour = (start_m, length_m)`` inserts a loop of that length off the reference at that arc length (a circle to
    the left, back to where it left), during which no reference matches (``metadata["on_route"]`` marks the frames
    on the route).
    """
    odo = _check(n_frames, 0.1, 0.0, odometry, (1.0, 1.0), 1.0, 10.0)
    if not (int(n_ref) == n_ref >= 2 and int(k) == k >= 1 and 0.0 <= inlier <= 1.0):
        raise ValueError(f"simulate_route_log: need n_ref >= 2, k >= 1, inlier in [0, 1]; got {n_ref}, {k}, {inlier}")
    rng = np.random.default_rng(seed)
    length = 0.1 * n_frames
    s_ref = np.linspace(0.0, length, n_ref)
    s_q = np.clip(0.1 * np.arange(n_frames) + 0.05, 0, length)
    poses = _route_pose(np.concatenate([s_ref, s_q]))
    ref, gt = poses[:n_ref], poses[n_ref:]
    gt[:, :2] += lateral_m * np.column_stack([-np.sin(gt[:, 2]), np.cos(gt[:, 2])])
    on_route = np.ones(n_frames, dtype=bool)
    if detour is not None:
        s0, loop_m = detour
        i0 = max(1, int(np.searchsorted(s_q, s0)))
        radius = loop_m / (2 * np.pi)
        phi = np.arange(1, int(loop_m / 0.1)) * 0.1 / radius
        loop = se2.compose(gt[i0 - 1], np.column_stack([radius * np.sin(phi), radius * (1 - np.cos(phi)), phi]))
        gt = np.concatenate([gt[:i0], loop, gt[i0:]])
        s_q = np.concatenate([s_q[:i0], np.full(len(loop), s_q[i0 - 1]), s_q[i0:]])
        on_route = np.concatenate([on_route[:i0], np.zeros(len(loop), dtype=bool), on_route[i0:]])
        n_frames = len(gt)
    odom = _odometry(gt, odo, rng)
    true = np.clip(np.rint(s_q / (length / (n_ref - 1))).astype(np.int64), 0, n_ref - 1)  # nearest reference
    # candidates: random places, with the true place and its neighbours at rank r (0 where the best match is right)
    rows = np.flatnonzero(on_route)
    cand = rng.integers(0, n_ref, (n_frames, k))
    rank = np.where(rng.random(n_frames) < inlier, 0, rng.integers(1, max(2, min(48, k - 4)), n_frames))
    for o, off in enumerate((0, 1, -1, 2, -2)):
        if o < k:
            cand[rows, np.minimum(rank + o, k - 1)[rows]] = np.clip(true + off, 0, n_ref - 1)[rows]
    dist = np.sort(rng.uniform(*DISTANCE_IN, (n_frames, k)), axis=1).astype(np.float32)
    match = cand[:, 0]
    label = (np.abs(s_ref[match] - s_ref[true]) <= 1.0) & on_route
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
        candidates=MatchCandidates(cand, dist, np.full(n_frames, DISTANCE_OUT[1], dtype=np.float32)),
        metadata={"synthetic": True, "generator": "simulate_route_log", "seed": seed, "on_route": on_route},
    )


def _check(
    n_frames: int,
    step_m: float,
    outlier_fraction: float,
    odometry: str | SimulatedOdometry,
    monitor: tuple[float, float],
    tolerance_m: float,
    rate_hz: float,
) -> SimulatedOdometry:
    """Validate the arguments (ValueError: they come from code, not from a user's file); the odometry model."""
    if int(n_frames) != n_frames or n_frames < 1:
        raise ValueError(f"simulate_log: n_frames must be an integer >= 1, got {n_frames!r}")
    for name, v in (("step_m", step_m), ("tolerance_m", tolerance_m), ("rate_hz", rate_hz)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"simulate_log: {name} must be > 0, got {v!r}")
    if not 0.0 <= outlier_fraction <= 1.0:
        raise ValueError(f"simulate_log: outlier_fraction must be in [0, 1], got {outlier_fraction!r}")
    if len(monitor) != 2 or not all(0.0 < r <= 1.0 for r in monitor):
        raise ValueError(f"simulate_log: monitor must be (recall, precision), each in (0, 1], got {monitor!r}")
    if isinstance(odometry, SimulatedOdometry):
        return odometry
    if odometry not in ODOMETRY_PRESETS:
        raise ValueError(f"simulate_log: odometry must be one of {sorted(ODOMETRY_PRESETS)}, got {odometry!r}")
    return ODOMETRY_PRESETS[odometry]


def _route_pose(s: np.ndarray) -> np.ndarray:
    """Poses (N, 3) on the route at arc lengths ``s`` (metres); integrated exactly enough at 1 cm."""
    fine = np.arange(0.0, float(s.max()) + 0.02, 0.01)
    yaw = 0.9 * np.sin(fine / 23.0) + 0.5 * np.sin(fine / 9.0)
    mid = 0.5 * (yaw[1:] + yaw[:-1])  # midpoint rule per 1 cm segment
    x = np.concatenate([[0.0], np.cumsum(0.01 * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(0.01 * np.sin(mid))])
    return np.column_stack([np.interp(s, fine, x), np.interp(s, fine, y), np.interp(s, fine, yaw)])


def _route(n: int, step_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference poses, query ground truth and each query frame's true place."""
    n_ref = n + _EXTRA_PLACES
    i = np.arange(n)
    s_q = step_m * (i + _SPEED_AMPLITUDE * np.sin(2.0 * np.pi * i / _SPEED_PERIOD))
    poses = _route_pose(np.concatenate([step_m * np.arange(n_ref), s_q]))
    ref, on_route = poses[:n_ref], poses[n_ref:]
    normal = np.column_stack([-np.sin(on_route[:, 2]), np.cos(on_route[:, 2])])
    gt = np.column_stack([on_route[:, :2] + _LATERAL_M * normal, on_route[:, 2]])
    # nearest reference place: the closest of the few around the along-track estimate
    cand = np.clip(np.rint(s_q / step_m).astype(np.int64)[:, None] + np.arange(-2, 3), 0, n_ref - 1)
    d2 = np.sum((ref[cand, :2] - gt[:, None, :2]) ** 2, axis=2)
    return ref, gt, cand[i, np.argmin(d2, axis=1)]


def _odometry(gt: np.ndarray, odo: SimulatedOdometry, rng: np.random.Generator) -> np.ndarray:
    """Noisy increments of the ground truth, integrated from ``_ODOM_ORIGIN``; (N, 3)."""
    inc = se2.increments(gt)
    d = np.hypot(inc[:, 0], inc[:, 1])
    sigma = np.asarray(odo.sigma0)[None] + d[:, None] * np.asarray(odo.sigma_per_m)[None]
    meas = inc + sigma * rng.standard_normal(inc.shape)
    meas[:, 0] += odo.scale_error * inc[:, 0]
    meas[:, 2] += odo.yaw_bias_rad_per_m * d
    return dead_reckon(meas, _ODOM_ORIGIN)


def _outlier_places(ref: np.ndarray, true_idx: np.ndarray, step_m: float, rng: np.random.Generator) -> np.ndarray:
    """A wrong place for each true place: ``OUTLIER_ALONG_M`` along the route and ``OUTLIER_MIN_M`` from it."""
    lo = max(1, int(np.ceil(OUTLIER_ALONG_M[0] / step_m - 1e-9)))
    hi = max(lo, int(np.floor(OUTLIER_ALONG_M[1] / step_m + 1e-9)))
    out = np.empty_like(true_idx)
    todo = np.arange(len(true_idx))
    for _ in range(200):  # rejection sampling; a draw is rejected only where the route curls back
        if todo.size == 0:
            return out
        shift = rng.integers(lo, hi + 1, todo.size) * rng.choice([-1, 1], todo.size)
        cand = (true_idx[todo] + shift) % len(ref)
        ok = np.hypot(*(ref[cand, :2] - ref[true_idx[todo], :2]).T) >= OUTLIER_MIN_M
        out[todo[ok]] = cand[ok]
        todo = todo[~ok]
    if todo.size == 0:
        return out
    raise ValueError(
        f"simulate_log: the route ({len(ref)} places) is too short for outliers {OUTLIER_MIN_M} m from the true place"
    )


def _simulated_monitor(label: np.ndarray, recall: float, precision: float, rng: np.random.Generator) -> np.ndarray:
    """Accept ``round(recall n_in)`` random inliers and the number of outliers that gives ``precision``."""
    inl, outl = np.flatnonzero(label), np.flatnonzero(~label)
    n_tp = int(round(recall * inl.size))
    n_fp = min(outl.size, int(round(n_tp * (1.0 - precision) / precision)))
    accept = np.zeros(label.size, dtype=bool)
    accept[rng.permutation(inl)[:n_tp]] = True
    accept[rng.permutation(outl)[:n_fp]] = True
    return accept
