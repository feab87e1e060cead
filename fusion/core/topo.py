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
  (:class:`~vprfuse.fusion.core.observations.MatchCandidates`), turned into a pointing distribution over the
  references whose share near the best match is the monitor's calibrated probability where the monitor accepts the
  match (the image's own share elsewhere), mixed with "the image says nothing"; see :func:`measurement_ratios` for
  the model and its derivation. Frames closer than the decorrelation length count as one look (their
  log-likelihoods are scaled down);
* **start**: uniform over the route (global localization: no initial guess).

``causal`` is the forward filter; ``smooth`` the forward-backward marginals, with the forward beliefs kept at
``sqrt(N)`` checkpoints and recomputed segment by segment, so memory is ``O(sqrt(N) * cells)``. Both cost
``O(N * cells)`` plus ``O(N * K)``.

The estimate of a frame is the belief's mode refined by the mean within one tolerance of it; ``position_sigma_m``
is the half-width of the interval centred there that holds 68.3 % of the belief (large while other hypotheses hold
more than 32 % of it), and
``info["confidence"]`` the mass within one tolerance. Poses are read off the reference at the estimated arc length
(its position and heading), so a query that drives beside the reference is reported on the reference line.

One module, over 500 lines, because the filter and the smoother share the grid, the motion model and the
measurement model.
"""

from __future__ import annotations

import functools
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
]


@dataclass(frozen=True)
class RouteGrid:
    """A uniform grid over the reference's arc length and how references and cells map onto each other.

    Attributes
    ----------
    cell_m : float
        Cell size, metres.
    cell_s : ndarray, shape (n_cells,)
        Arc length of each cell centre, metres.
    ref_s : ndarray, shape (n_ref,)
        Arc length of each reference frame, metres.
    cell_ref : ndarray of int, shape (n_cells,)
        The reference nearest each cell: a cell's likelihood is its nearest reference's.
    ref_cell : ndarray of int, shape (n_ref,)
        The cell each reference lies in (which also takes that reference's likelihood where it is higher: several
        references can share a cell).
    shared : bool
        Some reference is nobody's nearest (references denser than cells), so ``ref_cell`` matters.
    """

    cell_m: float
    cell_s: np.ndarray
    ref_s: np.ndarray
    cell_ref: np.ndarray
    ref_cell: np.ndarray
    shared: bool

    @property
    def n(self) -> int:
        return int(self.cell_s.shape[0])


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
    n = max(1, int(math.ceil(length / cell_m - 1e-9)) + 1)  # the last cell reaches the end of the route
    cell_s = np.arange(n) * cell_m
    pos = np.searchsorted(ref_s, cell_s)  # ref_s is non-decreasing
    lo = np.clip(pos - 1, 0, len(ref_s) - 1)
    hi = np.clip(pos, 0, len(ref_s) - 1)
    nearest = np.where(np.abs(ref_s[lo] - cell_s) <= np.abs(ref_s[hi] - cell_s), lo, hi)
    own = np.clip(np.rint(ref_s / cell_m).astype(np.int64), 0, n - 1)
    shared = bool(len(np.unique(nearest)) < len(ref_s))
    return RouteGrid(float(cell_m), cell_s, ref_s, nearest.astype(np.int64), own, shared)


def measurement_ratios(
    candidates: MatchCandidates,
    ref_s: np.ndarray,
    tolerance_m: float,
    weight: float,
    probability: np.ndarray | None,
    temperature_scale: float,
    p_range: tuple[float, float] = (0.05, 0.95),
    verified: np.ndarray | None = None,
    best_index: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Per-frame likelihood ratios of the candidate references against a non-candidate one, shape (N, K).

    Model. Let ``d_j`` be the frame's descriptor distance to reference ``j`` and ``l_j = exp(-(d_j - d_min) / tau)``
    the exponential tilt that turns distances into a "pointing" distribution over references, ``pi_j = l_j / Z``
    (``Z = sum_j l_j``; every non-candidate counts at the ``K``-th candidate's ``l_K``, an upper bound, exact when
    ``K = n_ref``).

    The monitor's calibrated probability ``p`` (clipped to ``p_range``) is the probability that the true place lies
    within one tolerance of the best match: the pointing distribution's own mass there, ``pi(N)``, is replaced by
    ``p`` (``pi_j p / pi(N)`` inside, ``pi_j (1 - p) / (1 - pi(N))`` outside), while the rest of the distance vector
    still counts. Without a monitor, ``pi`` is used as it is.

    ``verified`` (N,) bool: the frames whose match the monitor accepts; only their ``p`` replaces ``pi(N)``, the
    other frames keep ``pi``. Below the monitor's operating threshold its probability is not calibrated where places
    repeat (look-alikes get a mid-high ``p`` whichever of them is the true one), and read frame after frame it pulls
    the belief onto one look-alike; the threshold is where the monitor's precision was set.

    ``best_index`` (N,): the reference of the match the monitor judged (the VPR best match); ``p`` is placed around
    it. Default: the first candidate, the same reference unless the candidates are standardised
    (:class:`~vprfuse.integrity.matching.MatchCandidates`), which then still hold it.

    The frame then either points at the place (probability ``weight``) or carries no information (a changed or
    aliased scene): ``L_j = weight pi'_j + (1 - weight) / n_ref``. Only ratios between places matter, so the ratio
    to a non-candidate reference is returned. A distinctive frame (small ``Z``) moves the belief far more than a
    flat one.

    ``tau_i = temperature_scale * (row_median_i - d_min_i)``: the tilt in units of the frame's own spread of
    distances, so the model does not depend on the descriptor's scale (and uses no other frame: it is causal).

    Returns
    -------
    ratios : ndarray, shape (N, K), float32
    tau : float
        The median temperature (distance units).
    """
    d = candidates.distance  # float32 (N, K): the N x K work runs in float32
    n_ref = len(ref_s)
    d_min = d[:, :1]
    spread = candidates.row_median[:, None] - d_min
    spread = np.where(spread > 0, spread, np.maximum(d[:, -1:] - d_min, np.float32(1e-6)))
    tau = temperature_scale * spread
    pi = np.exp((d_min - d) / tau)
    k = d.shape[1]
    z = pi.sum(axis=1, keepdims=True, dtype=np.float64) + (n_ref - k) * pi[:, -1:]
    pi /= z.astype(np.float32)
    pi_out = pi[:, -1:].astype(np.float64)
    if probability is not None:
        s_c = ref_s.astype(np.float32)[candidates.index]
        s_best = s_c[:, :1] if best_index is None else ref_s.astype(np.float32)[np.asarray(best_index)][:, None]
        near = np.abs(s_c - s_best) <= np.float32(tolerance_m)
        mass = np.clip(np.einsum("ij,ij->i", pi, near, dtype=np.float64)[:, None], 1e-12, 1 - 1e-12)
        p = np.clip(np.asarray(probability, dtype=np.float64), *p_range)[:, None]
        if verified is not None:
            p = np.where(np.asarray(verified, dtype=bool)[:, None], p, mass)
        inside, outside = p / mass, (1.0 - p) / (1.0 - mass)
        factor = near * (inside - outside).astype(np.float32)
        factor += outside.astype(np.float32)
        pi *= factor
        pi_out = pi_out * outside
    bg = (1.0 - weight) / n_ref
    out = pi
    out *= np.float32(weight)
    out += np.float32(bg)
    out /= (weight * pi_out + bg).astype(np.float32)
    return out, float(np.median(tau))


@dataclass
class TopoResult:
    """Per-frame output of :func:`run_topo` (shape (N,) each): arc length (m), spread (m), confidence."""

    s_m: np.ndarray
    sigma_m: np.ndarray
    confidence: np.ndarray
    info: dict[str, Any]


@functools.lru_cache(maxsize=4096)
def _kernel(var_q: float) -> np.ndarray:
    """Normalised discrete Gaussian of variance ``var_q`` (cells^2) on offsets -r..r, r = ceil(4 sigma)."""
    if var_q <= 1e-3:
        return np.ones(1)
    r = int(math.ceil(4.0 * math.sqrt(var_q)))
    o = np.arange(-r, r + 1, dtype=np.float64)
    w = np.exp(-0.5 * o * o / var_q)
    w /= w.sum()
    w.flags.writeable = False
    return w


class _Motion:
    """The motion operator of one frame: integer shift, Gaussian kernel and the uniform share it mixes in."""

    __slots__ = ("shift", "kernel", "lam")

    def __init__(self, shift: int, var: float, lam: float) -> None:
        self.shift = shift
        self.lam = lam
        self.kernel = _kernel(float(f"{var:.2g}"))  # 2 significant digits: kernels are shared across frames

    def forward(self, b: np.ndarray) -> np.ndarray:
        out = _shift_conv(b, self.kernel, self.shift)
        if self.lam > 0:
            total = out.sum()
            out *= 1.0 - self.lam
            out += self.lam * total / len(out)
        return out

    def backward(self, beta: np.ndarray) -> np.ndarray:
        """The transpose of :meth:`forward` (the mixing is symmetric; the kernel runs the other way)."""
        if self.lam > 0:
            total = beta.sum()
            beta = beta * (1.0 - self.lam)
            beta += self.lam * total / len(beta)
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


class _Likelihood:
    """Multiplies a vector over the cells by one frame's likelihood ratios (1 outside the candidates' cells).

    Each reference's cells are a contiguous run (nearest-reference mapping on a monotone arc length), so a frame
    touches only its candidates' runs: they are laid out flat for a chunk of frames at a time (bounded memory) and
    applied with one gather-scatter. Where several references share a cell (references denser than the grid), a
    cell takes the largest ratio of its references, per frame.
    """

    def __init__(self, index: np.ndarray, ratios: np.ndarray, grid: RouteGrid, chunk: int = 1024) -> None:
        self.index, self.ratios, self.grid, self.chunk = index, ratios, grid, chunk
        ar = np.arange(len(grid.ref_s))
        self.start = np.searchsorted(grid.cell_ref, ar, side="left")
        self.count = np.searchsorted(grid.cell_ref, ar, side="right") - self.start
        self._cached: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._r_ref = np.ones(len(grid.ref_s))

    def _layout(self, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._cached is not None and self._cached[0] == c:
            return self._cached[1:]
        rows = slice(c * self.chunk, (c + 1) * self.chunk)
        idx, r = self.index[rows], self.ratios[rows]
        cnt = self.count[idx]
        flat_cnt = cnt.ravel()
        offs = np.cumsum(flat_cnt) - flat_cnt
        total = int(flat_cnt.sum())
        cells = np.repeat(self.start[idx].ravel(), flat_cnt) + (np.arange(total) - np.repeat(offs, flat_cnt))
        vals = np.repeat(r.ravel(), flat_cnt)
        ptr = np.concatenate([[0], np.cumsum(cnt.sum(axis=1))])
        self._cached = (c, ptr, cells, vals)
        return ptr, cells, vals

    def apply(self, i: int, v: np.ndarray) -> np.ndarray:
        """``v`` times frame ``i``'s likelihood ratio per cell, in place; returns ``v``."""
        if self.grid.shared:
            idx = self.index[i]
            r = self.ratios[i].astype(np.float64)
            self._r_ref[idx] = r
            lik = self._r_ref[self.grid.cell_ref]
            np.maximum.at(lik, self.grid.ref_cell[idx], r)
            self._r_ref[idx] = 1.0
            v *= lik
            return v
        ptr, cells, vals = self._layout(i // self.chunk)
        j = i % self.chunk
        c = cells[ptr[j] : ptr[j + 1]]
        v[c] *= vals[ptr[j] : ptr[j + 1]]
        return v


#: Mass of the interval centred on the estimate that ``position_sigma_m`` is the half-width of (a Gaussian's 1 sigma).
CREDIBLE_MASS = 0.6827


def _frame_stats(g: np.ndarray, grid: RouteGrid, half: int) -> tuple[float, float, float, float]:
    """(estimate m, spread m, confidence, total) of an unnormalised belief ``g``.

    The spread is the half-width of the smallest interval centred on the mode's cell that holds
    :data:`CREDIBLE_MASS` of the belief: a Gaussian belief's sigma, and the distance to the other hypotheses while
    they hold more than 32 % of the mass. Unlike the root-mean-square spread, it does not count the kidnap
    prior's thin uniform share at its full distance.
    """
    total = float(g.sum())
    if not (total > 0 and math.isfinite(total)):
        return float("nan"), float("nan"), 0.0, total
    n = len(g)
    c = int(np.argmax(g))
    lo, hi = max(0, c - half), min(n, c + half + 1)
    win = g[lo:hi]
    mass = float(win.sum())
    s = float(np.dot(win, grid.cell_s[lo:hi]) / mass) if mass > 0 else float(grid.cell_s[c])
    target = CREDIBLE_MASS * total
    if mass >= target:  # the usual, confident case: the interval lies inside the window already summed
        cells = win.tolist()
        held, k = cells[c - lo], 0
        while held < target and k < half:
            k += 1
            held += (cells[c - k - lo] if c - k >= lo else 0.0) + (cells[c + k - lo] if c + k < hi else 0.0)
        return s, (k + 0.5) * grid.cell_m, mass / total, total
    return s, _credible_half_width(g, c, target, half) * grid.cell_m, mass / total, total


def _credible_half_width(g: np.ndarray, c: int, target: float, k_max: int = 8) -> float:
    """Half-width, in cells, of the smallest run of cells centred on ``c`` whose sum reaches ``target``: ``k + 1/2``
    for cells ``c - k .. c + k``. The window grows eightfold until it holds the target, so a sharp belief costs a few
    small sums and a spread one no more than one pass."""
    n = len(g)
    k_max = max(1, k_max)
    while True:
        a, b = max(0, c - k_max), min(n, c + k_max + 1)
        run = np.cumsum(g[a:b])
        k = np.arange(k_max + 1)
        upper = np.minimum(c + k, b - 1) - a
        lower = np.maximum(c - k, a) - a  # first cell in, relative to a
        held = run[upper] - np.where(lower > 0, run[lower - 1], 0.0)
        if held[-1] >= target or (a == 0 and b == n):
            return min(int(np.searchsorted(held, target)), k_max) + 0.5
        k_max *= 8


def run_topo(
    obs: VPRObservations,
    probability: np.ndarray | None,
    mode: str,
    config: TopoConfig,
    progress: bool = False,
    verified: np.ndarray | None = None,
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
    verified : ndarray of bool, shape (N,), or None
        The frames whose match the monitor accepts: with ``config.monitor_frames == "accepted"`` only their
        ``probability`` is read; None: every frame's.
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
        verified if config.monitor_frames == "accepted" else None,
        obs.match_index,
    )
    # information per independent look: frames closer than the decorrelation length see the same scene
    steps = np.concatenate([[np.inf], np.hypot(*np.diff(obs.odom_xyyaw[:, :2], axis=0).T)])
    decor = config.decorrelation_m if config.decorrelation_m is not None else 2.0 * obs.tolerance_m
    alpha = np.minimum(1.0, steps / decor) if decor > 0 else np.ones(len(obs))
    if np.any(alpha < 1.0):
        np.power(ratios, alpha[:, None].astype(np.float32), out=ratios)
    ops = _plan_motion(obs, grid, config)
    half = max(1, int(math.ceil(obs.tolerance_m / grid.cell_m)))
    n_frames, n_cells = len(obs), grid.n
    every = max(1, int(math.ceil(math.sqrt(n_frames))))  # smoothing checkpoints: O(sqrt(N)) beliefs in memory
    lik = _Likelihood(cand.index, ratios, grid, chunk=every * max(1, 1024 // every))  # a segment never spans two
    setup_s = time.perf_counter() - t0

    def predict(i: int, b: np.ndarray) -> np.ndarray:
        op = ops[i]
        return b if op is None else op.forward(b)

    def rescale(b: np.ndarray, total: float) -> np.ndarray:
        """Keep an unnormalised belief in floating range; a lost one (no mass left) starts again uniform."""
        if not (total > 0 and math.isfinite(total)):
            return np.full(n_cells, 1.0 / n_cells)
        if not (1e-100 < total < 1e100):
            b *= 1.0 / total
        return b

    s = np.empty(n_frames)
    sig = np.empty(n_frames)
    conf = np.empty(n_frames)
    checkpoints: dict[int, np.ndarray] = {}
    b = np.full(n_cells, 1.0 / n_cells)
    t0 = time.perf_counter()
    for i in tqdm(range(n_frames), desc="topo forward", unit="frame", disable=not progress, leave=False):
        b = lik.apply(i, predict(i, b))
        if mode == "causal":
            s[i], sig[i], conf[i], total = _frame_stats(b, grid, half)
            b = rescale(b, total)
        elif i % every == 0:
            b = rescale(b, float(b.sum()))
            checkpoints[i] = b / b.sum()
        elif i % 16 == 0:
            b = rescale(b, float(b.sum()))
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
        bar = tqdm(total=n_frames, desc="topo backward", unit="frame", disable=not progress, leave=False)
        for a in sorted(checkpoints, reverse=True):
            z = min(n_frames, a + every)
            seg = [checkpoints.pop(a)]
            for i in range(a + 1, z):
                nxt = lik.apply(i, predict(i, seg[-1].copy()))
                seg.append(rescale(nxt, float(nxt.sum())) if (i - a) % 16 == 0 else nxt)
            for i in range(z - 1, a - 1, -1):
                s[i], sig[i], conf[i], _ = _frame_stats(seg[i - a] * beta, grid, half)
                if i > 0:
                    op = ops[i]
                    beta = lik.apply(i, beta)
                    beta = beta if op is None else op.backward(beta)
                    if i % 16 == 0:
                        m = beta.max()
                        beta = beta * (1.0 / m) if m > 0 and math.isfinite(m) else np.ones(n_cells)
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
    res = run_topo(obs, policy.probability(obs), mode, cfg, verified=policy.verified(obs))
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
