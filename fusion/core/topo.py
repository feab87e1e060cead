"""Topometric localization: a discrete Bayes filter (and forward-backward smoother) over the reference's arc length.

A robot that repeats a taught route is a one-dimensional problem: where along the reference is it? The state is the
arc length ``s`` on a uniform grid of cells (:class:`RouteGrid`); the belief is a probability per cell. Per frame:

* **motion**: the odometry step's forward component ``dx`` (body frame, signed) shifts the belief by ``dx`` with
  Gaussian spread ``sigma^2 = sigma0^2 + q_rw^2 |dx| + (k dx)^2``: a random walk per metre plus a relative (scale)
  term ``k``, the wheel-radius uncertainty. Sub-cell steps are accumulated and applied once they reach half a cell
  (a fractional shift on a grid would either stall or smear the belief). A small share of the mass,
  ``1 - exp(-|dx| / kidnap_length_m)``, is spread uniformly: the prior that the robot was moved (or the belief is
  wrong), which lets the filter recover from a kidnap;
* **measurement**: the frame's whole distance vector, through its ``K`` nearest references
  (:class:`~vprfuse.fusion.core.observations.MatchCandidates`). See :func:`measurement_ratios` for the model and
  its derivation: a mixture of "the image points at the place" (weight ``w``, the monitor's calibrated probability)
  and "the image says nothing" (``1 - w``);
* **start**: uniform over the route (global localization: no initial guess).

``causal`` is the forward filter; ``smooth`` the forward-backward marginals, with the forward beliefs kept at
``sqrt(N)`` checkpoints and recomputed segment by segment, so memory is ``O(sqrt(N) * cells)``. Both cost
``O(N * cells)`` plus ``O(N * K)``.

The estimate of a frame is the belief's mode refined by the mean within one tolerance of it; ``position_sigma_m``
is the belief's root-mean-square spread about that estimate (large while several hypotheses are alive), and
``info["confidence"]`` the mass within one tolerance. Poses are read off the reference at the estimated arc length
(its position and heading), so a query that drives beside the reference is reported on the reference line.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from vprfuse.datasets.traverse import path_length_m
from vprfuse.errors import DataError
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.config import LocalizerConfig, TopoConfig
from vprfuse.fusion.core.observations import Estimate, MatchCandidates, VPRObservations
from vprfuse.fusion.core.policies import Policy

__all__ = [
    "RouteGrid",
    "TopoResult",
    "localize_topo",
    "measurement_ratios",
    "pose_at",
    "route_grid",
    "run_topo",
    "topo_probability",
]


@dataclass(frozen=True)
class RouteGrid:
    """A uniform grid over the reference's arc length and which cells each reference's likelihood covers.

    Attributes
    ----------
    cell_m : float
        Cell size, metres.
    cell_s : ndarray, shape (n_cells,)
        Arc length of each cell centre, metres.
    ref_s : ndarray, shape (n_ref,)
        Arc length of each reference frame, metres.
    ptr, cells : ndarray of int
        CSR map reference -> cells: reference ``j`` covers ``cells[ptr[j]:ptr[j + 1]]`` (the cells whose nearest
        reference it is, and the cell it lies in).
    """

    cell_m: float
    cell_s: np.ndarray
    ref_s: np.ndarray
    ptr: np.ndarray
    cells: np.ndarray

    @property
    def n(self) -> int:
        return int(self.cell_s.shape[0])

    def cells_of(self, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cells covered by references ``refs`` (M,), and for each cell the position in ``refs`` it came from."""
        start, stop = self.ptr[refs], self.ptr[refs + 1]
        counts = stop - start
        src = np.repeat(np.arange(len(refs)), counts)
        offs = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        return self.cells[np.repeat(start, counts) + offs], src


def route_grid(ref_xyyaw: np.ndarray, tolerance_m: float, cell_m: float | None = None) -> RouteGrid:
    """The grid over the reference route: ``cell_m`` metres (default: the median reference spacing, kept within
    [tolerance / 10, tolerance / 2] so that a cell never spans the tolerance)."""
    ref_s = path_length_m(ref_xyyaw)
    length = float(ref_s[-1])
    if cell_m is None:
        steps = np.diff(ref_s)
        steps = steps[steps > 1e-9]
        med = float(np.median(steps)) if len(steps) else tolerance_m / 2
        cell_m = float(np.clip(med, tolerance_m / 10, tolerance_m / 2))
    n = max(1, int(math.floor(length / cell_m)) + 1)
    cell_s = np.arange(n) * cell_m
    # every cell takes its nearest reference; every reference also covers the cell it lies in
    order = np.argsort(ref_s, kind="stable")
    pos = np.searchsorted(ref_s[order], cell_s)
    lo = order[np.clip(pos - 1, 0, len(order) - 1)]
    hi = order[np.clip(pos, 0, len(order) - 1)]
    nearest = np.where(np.abs(ref_s[lo] - cell_s) <= np.abs(ref_s[hi] - cell_s), lo, hi)
    own = np.clip(np.rint(ref_s / cell_m).astype(np.int64), 0, n - 1)
    ref_of = np.concatenate([nearest, np.arange(len(ref_s))])
    cell_of = np.concatenate([np.arange(n), own])
    pairs = np.unique(np.column_stack([ref_of, cell_of]), axis=0)  # sorted by reference
    ptr = np.searchsorted(pairs[:, 0], np.arange(len(ref_s) + 1))
    return RouteGrid(float(cell_m), cell_s, ref_s, ptr.astype(np.int64), pairs[:, 1].astype(np.int64))


def measurement_ratios(
    candidates: MatchCandidates,
    ref_s: np.ndarray,
    tolerance_m: float,
    weight: float,
    probability: np.ndarray | None,
    temperature_scale: float,
    p_range: tuple[float, float] = (0.05, 0.95),
) -> tuple[np.ndarray, float]:
    """Per-frame likelihood ratios of the candidate references against a non-candidate one, shape (N, K).

    Model. Let ``d_j`` be the frame's descriptor distance to reference ``j`` and ``l_j = exp(-(d_j - d_min) / tau)``
    the exponential tilt that turns distances into a "pointing" distribution over references, ``pi_j = l_j / Z``
    (``Z = sum_j l_j``; every non-candidate counts at the ``K``-th candidate's ``l_K``, an upper bound, exact when
    ``K = n_ref``).

    The monitor's calibrated probability ``p`` (clipped to ``p_range``) is the probability that the true place lies
    within one tolerance of the best match: the pointing distribution's own mass there, ``pi(N)``, is replaced by
    ``p`` (``pi_j p / pi(N)`` inside, ``pi_j (1 - p) / (1 - pi(N))`` outside), so a doubted best match loses its
    weight while the rest of the distance vector still counts. Without a monitor, ``pi`` is used as it is.

    The frame then either points at the place (probability ``weight``) or carries no information (a changed or
    aliased scene): ``L_j = weight pi'_j + (1 - weight) / n_ref``. Only ratios between places matter, so the ratio
    to a non-candidate reference is returned. A distinctive frame (small ``Z``) moves the belief far more than a
    flat one.

    ``tau = temperature_scale * median_i(row_median_i - d_min_i)``: the tilt in units of the log's own spread of
    distances, so the model does not depend on the descriptor's scale.

    Returns
    -------
    ratios : ndarray, shape (N, K)
    tau : float
        The temperature used (distance units).
    """
    d = candidates.distance.astype(np.float64)
    n_ref = len(ref_s)
    d_min = d[:, :1]
    spread = float(np.median(candidates.row_median.astype(np.float64) - d_min[:, 0]))
    if not spread > 0:
        spread = float(np.median(d[:, -1] - d_min[:, 0])) or 1.0
    tau = temperature_scale * spread
    ell = np.exp(-(d - d_min) / tau)
    k = d.shape[1]
    z = ell.sum(axis=1, keepdims=True) + (n_ref - k) * ell[:, -1:]
    pi = ell / z
    pi_out = pi[:, -1:].copy()
    if probability is not None:
        s_c = ref_s[candidates.index]
        near = np.abs(s_c - s_c[:, :1]) <= tolerance_m
        mass = np.clip(np.where(near, pi, 0.0).sum(axis=1, keepdims=True), 1e-12, 1 - 1e-12)
        p = np.clip(np.asarray(probability, dtype=np.float64), *p_range)[:, None]
        inside, outside = p / mass, (1.0 - p) / (1.0 - mass)
        pi = pi * np.where(near, inside, outside)
        pi_out = pi_out * outside
    bg = (1.0 - weight) / n_ref
    return (weight * pi + bg) / (weight * pi_out + bg), tau


@dataclass
class TopoResult:
    """Per-frame output of :func:`run_topo` (shape (N,) each): arc length (m), spread (m), confidence."""

    s_m: np.ndarray
    sigma_m: np.ndarray
    confidence: np.ndarray
    info: dict[str, Any]


class _Motion:
    """The motion operator of one frame: integer shift, Gaussian kernel and the uniform share it mixes in."""

    __slots__ = ("shift", "kernel", "lam")

    def __init__(self, shift: int, var: float, lam: float) -> None:
        self.shift = shift
        self.lam = lam
        if var > 1e-3:
            r = int(math.ceil(4.0 * math.sqrt(var)))
            o = np.arange(-r, r + 1, dtype=np.float64)
            w = np.exp(-0.5 * o * o / var)
            self.kernel = w / w.sum()
        else:
            self.kernel = np.ones(1)

    def forward(self, b: np.ndarray) -> np.ndarray:
        out = _shift_conv(b, self.kernel, self.shift)
        if self.lam > 0:
            out = (1.0 - self.lam) * out + self.lam * out.sum() / len(out)
        return out

    def backward(self, beta: np.ndarray) -> np.ndarray:
        """The transpose of :meth:`forward` (the mixing is symmetric; the kernel runs the other way)."""
        if self.lam > 0:
            beta = (1.0 - self.lam) * beta + self.lam * beta.sum() / len(beta)
        return _shift_conv(beta, self.kernel[::-1], -self.shift)


def _shift_conv(b: np.ndarray, kernel: np.ndarray, shift: int) -> np.ndarray:
    """``out[c] = sum_o kernel[o + r] b[c - shift - o]`` for o in [-r, r]; mass leaving the grid is lost."""
    n = len(b)
    r = (len(kernel) - 1) // 2
    full = np.convolve(b, kernel) if len(kernel) > 1 else b  # full[t] with t = c' + (o + r)
    lo = shift - r if len(kernel) > 1 else shift  # out[c] = full[c - lo]
    out = np.zeros(n)
    a, z = max(0, lo), min(n, lo + len(full))
    if z > a:
        out[a:z] = full[a - lo : z - lo]
    return out


def _plan_motion(obs: VPRObservations, grid: RouteGrid, cfg: TopoConfig) -> list[_Motion | None]:
    """The motion operator applied before each frame's measurement (None where nothing is due yet)."""
    steps = se2.increments(obs.odom_xyyaw)
    dx = steps[:, 0]
    dist = np.hypot(steps[:, 0], steps[:, 1])
    h = grid.cell_m
    var = cfg.motion_sigma0_m**2 + cfg.motion_sigma_per_sqrt_m**2 * dist + (cfg.motion_scale_sigma * dx) ** 2
    ops: list[_Motion | None] = [None]
    acc_mu = acc_var = 0.0
    keep = 1.0
    for i in range(len(dx)):
        acc_mu += dx[i] / h
        acc_var += var[i] / h**2
        keep *= math.exp(-dist[i] / cfg.kidnap_length_m)
        if abs(acc_mu) >= 0.5 or acc_var >= 0.25:
            shift = int(round(acc_mu))
            ops.append(_Motion(shift, acc_var, 1.0 - keep))
            acc_mu -= shift
            acc_var, keep = 0.0, 1.0
        else:
            ops.append(None)
    return ops


def _frame_stats(b: np.ndarray, grid: RouteGrid, half: int) -> tuple[float, float, float]:
    """(estimate m, spread m, confidence) of a normalised belief."""
    c = int(np.argmax(b))
    lo, hi = max(0, c - half), min(len(b), c + half + 1)
    win = b[lo:hi]
    mass = float(win.sum())
    s = float(np.dot(win, grid.cell_s[lo:hi]) / mass) if mass > 0 else float(grid.cell_s[c])
    d = grid.cell_s - s
    return s, math.sqrt(max(float(np.dot(b, d * d)), 0.0)), mass


def run_topo(
    obs: VPRObservations, probability: np.ndarray | None, mode: str, config: TopoConfig, progress: bool = False
) -> TopoResult:
    """The forward filter (``causal``) or forward-backward marginals (``smooth``) over the route grid.

    Parameters
    ----------
    obs : VPRObservations
        With ``candidates``.
    probability : ndarray, shape (N,), or None
        The monitor's probability per frame, or None for a filter that does not read it (see
        :func:`measurement_ratios`).
    mode : {"causal", "smooth"}
    config : TopoConfig
    progress : bool
        tqdm bars over the passes.
    """
    cand = obs.candidates
    if cand is None:
        raise DataError(
            "observations: field 'candidates' is missing; the topometric policies need each frame's nearest "
            "references (observe(..., candidates=K))"
        )
    t0 = time.perf_counter()
    grid = route_grid(obs.ref_xyyaw, obs.tolerance_m, config.cell_m)
    ratios, tau = measurement_ratios(
        cand,
        grid.ref_s,
        obs.tolerance_m,
        config.weight,
        probability,
        config.temperature_scale,
        (config.weight_min, config.weight_max),
    )
    # information per independent look: frames closer than the decorrelation length see the same scene
    steps = np.concatenate([[np.inf], np.hypot(*np.diff(obs.odom_xyyaw[:, :2], axis=0).T)])
    decor = config.decorrelation_m if config.decorrelation_m is not None else 2.0 * obs.tolerance_m
    alpha = np.minimum(1.0, steps / decor) if decor > 0 else np.ones(len(obs))
    log_r = np.log(ratios) * alpha[:, None]
    ops = _plan_motion(obs, grid, config)
    half = max(1, int(math.ceil(obs.tolerance_m / grid.cell_m)))
    n_frames, n_cells = len(obs), grid.n
    setup_s = time.perf_counter() - t0

    def measure(i: int, b: np.ndarray) -> np.ndarray:
        cells, src = grid.cells_of(cand.index[i].astype(np.int64))
        r = np.ones(n_cells)
        np.maximum.at(r, cells, np.exp(log_r[i, src]))
        return r

    def predict(i: int, b: np.ndarray) -> np.ndarray:
        op = ops[i]
        return b if op is None else op.forward(b)

    def normalise(b: np.ndarray) -> np.ndarray:
        total = b.sum()
        if not (total > 0 and math.isfinite(total)):
            return np.full(n_cells, 1.0 / n_cells)  # every hypothesis lost: start again (global localization)
        return b / total

    s = np.empty(n_frames)
    sig = np.empty(n_frames)
    conf = np.empty(n_frames)
    every = max(1, int(math.ceil(math.sqrt(n_frames))))
    checkpoints: dict[int, np.ndarray] = {}
    b = np.full(n_cells, 1.0 / n_cells)
    t0 = time.perf_counter()
    for i in tqdm(range(n_frames), desc="topo forward", unit="frame", disable=not progress, leave=False):
        b = normalise(predict(i, b) * measure(i, b)) if i else normalise(b * measure(0, b))
        if mode == "smooth":
            if i % every == 0:
                checkpoints[i] = b
        else:
            s[i], sig[i], conf[i] = _frame_stats(b, grid, half)
    forward_s = time.perf_counter() - t0
    info: dict[str, Any] = {
        "cell_m": grid.cell_m,
        "n_cells": n_cells,
        "candidates": cand.k,
        "temperature": tau,
        "setup_s": setup_s,
        "forward_s": forward_s,
    }
    if mode == "smooth":
        t0 = time.perf_counter()
        beta = np.ones(n_cells)
        starts = sorted(checkpoints, reverse=True)
        bar = tqdm(total=n_frames, desc="topo backward", unit="frame", disable=not progress, leave=False)
        for a in starts:
            z = min(n_frames, a + every)
            seg = [checkpoints.pop(a)]
            for i in range(a + 1, z):
                seg.append(normalise(predict(i, seg[-1]) * measure(i, seg[-1])))
            for i in range(z - 1, a - 1, -1):
                g = seg[i - a] * beta
                s[i], sig[i], conf[i] = _frame_stats(normalise(g), grid, half)
                if i > 0:
                    lb = measure(i, beta) * beta
                    op = ops[i]
                    beta = lb if op is None else op.backward(lb)
                    m = beta.max()
                    beta = beta / m if m > 0 and math.isfinite(m) else np.ones(n_cells)
            bar.update(z - a)
        bar.close()
        info["backward_s"] = time.perf_counter() - t0
    return TopoResult(s, sig, conf, info)


def pose_at(obs: VPRObservations, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference pose (N, 3) at arc lengths ``s_m`` (interpolated; heading from the local direction) and the nearest
    reference index (N,)."""
    ref = obs.ref_xyyaw
    ref_s = obs.ref_arclength_m
    keep = np.concatenate([[True], np.diff(ref_s) > 1e-9])
    rs, rxy = ref_s[keep], ref[keep]
    x = np.interp(s_m, rs, rxy[:, 0])
    y = np.interp(s_m, rs, rxy[:, 1])
    # heading: unwrap, interpolate, wrap
    yaw = se2.wrap_angle(np.interp(s_m, rs, np.unwrap(rxy[:, 2])))
    idx = np.clip(np.searchsorted(ref_s, s_m), 0, len(ref_s) - 1)
    prev = np.clip(idx - 1, 0, len(ref_s) - 1)
    idx = np.where(np.abs(ref_s[prev] - s_m) < np.abs(ref_s[idx] - s_m), prev, idx)
    return np.column_stack([x, y, yaw]), idx


def topo_probability(obs: VPRObservations, policy: Policy) -> np.ndarray | None:
    """The monitor's probability where ``policy`` reads it (``weighting="mixture"``), else None."""
    if not policy.needs_probability:
        return None
    if obs.probability is None:
        raise DataError(f"policy {policy.name!r}: observations have no 'probability' (the monitor's P(in tol))")
    return obs.probability


def localize_topo(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    """Localize one query traverse with the topometric filter (``causal``) or smoother (``smooth``).

    Returns
    -------
    Estimate
        ``xyyaw`` on the reference route at the estimated arc length; ``localized`` from the first frame whose
        confidence reaches ``config.topo.localized_confidence``; ``position_sigma_m`` the belief's spread (m);
        ``ref_index`` the nearest reference; ``info`` with ``confidence`` (N,), ``arclength_m`` (N,) and timings.
    """
    cfg = config.topo
    t0 = time.perf_counter()
    res = run_topo(obs, topo_probability(obs, policy), mode, cfg)
    xyyaw, ref_index = pose_at(obs, res.s_m)
    ok = res.confidence >= cfg.localized_confidence
    localized = np.zeros(len(obs), dtype=bool)
    if ok.any():
        localized[int(np.argmax(ok)) :] = True
    xyyaw[~localized] = np.nan
    info = dict(res.info)
    info.update(
        confidence=res.confidence,
        arclength_m=res.s_m,
        first_localized=int(np.argmax(localized)) if localized.any() else None,
        total_s=time.perf_counter() - t0,
    )
    return Estimate(
        times_s=obs.times_s.copy(),
        xyyaw=xyyaw,
        localized=localized,
        position_sigma_m=np.where(localized, res.sigma_m, np.nan),
        ref_index=np.where(localized, ref_index, -1),
        policy=policy.name,
        mode=mode,
        info=info,
    )
