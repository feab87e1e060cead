"""Self-calibration: a monitor's acceptance threshold re-fitted, without ground truth, on the log it judges.

A threshold chosen on held-out folds of the training routes sits where the calibrated scores of *those* routes reach
the target precision, often in the last percent of their distribution. On a route the monitor never saw the scores
shift as a whole (the ranking survives: good matches still score above wrong ones), and a threshold in the tail can
leave nothing above it. The log's own scores say where its good matches are: in logit space they form an upper
mode, the wrong matches a lower one.

The rule, per query log. A smoother reads the whole log, so :func:`whole_log_threshold` fits once over every frame
(rules 2-4). A causal run may read only the past (:func:`sequence_thresholds`: frame ``k``'s threshold reads the
scores of frames ``< c <= k``):

1. Until ``min_frames`` scores are seen, the trained threshold applies.
2. Then, every ``refit_every`` frames, a two-component Gaussian mixture is fitted by EM to the logits of every score
   seen so far (deterministic start at the 10th and 90th percentiles); a fit is adopted once two successive fits
   agree within ``stable`` (early fits on a log whose conditions change along the way mislead).
3. The log's threshold is the lowest seen score of the run of scores, from the top down, that are each at least
   ``posterior`` likely to come from the upper component: stricter than a precision target, because Gaussian tails
   understate how far the wrong matches' scores reach. Scores tied at the log's lowest or highest value (a
   saturated network) stay out of the fit. A second, independent bound: the threshold keeps at most ``share`` of
   the good matches the monitor itself expects on this log (the mean of its calibrated scores, times the log's
   length); of the two the higher holds. A mixture can split one group in two; a calibration trained on a world with
   mostly good matches overcounts them on a harder one; each catches the other's mistake. Where the mixture finds
   no upper run (one mode: a log of almost only good, or only wrong, matches), the share bound alone lowers the
   threshold if the monitor rates the log as mostly good (mean probability at least 0.5), else nothing changes.
4. It only ever *lowers* the trained threshold, and never below ``floor`` (the paper's 0.5: the monitor still
   calls an accepted match more likely right than wrong), nor below the trained threshold where that is lower.

A log whose mixture has no upper mode that clears the rule (all good, all wrong, or too mixed) keeps the trained
threshold. The cost of reading the log: in its first ``min_frames`` frames nothing changes; a log made only of
aliased matches whose scores still form two modes above the floor would be trusted more than the trained threshold
allows, which is why the floor and the cap stay.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vprfuse.errors import ConfigError

__all__ = [
    "DEFAULT_FLOOR",
    "DEFAULT_MIN_FRAMES",
    "DEFAULT_POSTERIOR",
    "DEFAULT_REFIT_EVERY",
    "DEFAULT_SHARE",
    "DEFAULT_STABLE",
    "Mixture",
    "fit_mixture",
    "log_threshold",
    "sequence_thresholds",
    "whole_log_threshold",
]

#: Each match above the log's threshold is at least this likely to belong to the log's upper score mode.
DEFAULT_POSTERIOR = 0.99
#: Self-calibration accepts at most this share of the log's good matches as the monitor itself counts them (the
#: mean of its calibrated scores).
DEFAULT_SHARE = 0.4
#: The lowest threshold self-calibration may set (the paper's operating point).
DEFAULT_FLOOR = 0.5
#: Scores seen before the first fit (at 10 Hz, 20 s).
DEFAULT_MIN_FRAMES = 200
#: Frames between refits.
DEFAULT_REFIT_EVERY = 50
#: A causal fit is adopted once two successive fits' thresholds differ by at most this.
DEFAULT_STABLE = 0.02

_MIN_FIT = 20  # fewer distinct scores than this give no fit
_MIN_RUN = 5  # an upper run of fewer scores is no mode
_EPS = 1e-6  # scores are clipped to [eps, 1 - eps] before the logit: a saturated network gives exact 0 or 1


@dataclass(frozen=True)
class Mixture:
    """A two-component Gaussian mixture in logit space; index 1 is the upper component.

    Attributes
    ----------
    weights, means, sds : ndarray, shape (2,)
        Mixing weights, means and standard deviations of ``logit(score)``.
    """

    weights: np.ndarray
    means: np.ndarray
    sds: np.ndarray

    def upper_posterior(self, z: np.ndarray) -> np.ndarray:
        """P(upper component | logit score ``z``), shape of ``z``."""
        z = np.asarray(z, dtype=np.float64)
        parts = zip(self.weights, self.means, self.sds, strict=True)
        dens = [w / s * np.exp(-0.5 * ((z - m) / s) ** 2) for w, m, s in parts]
        total = dens[0] + dens[1]
        return np.where(total > 0, dens[1] / np.where(total > 0, total, 1.0), (z > self.means[1]).astype(float))


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), _EPS, 1.0 - _EPS)
    return np.log(p / (1.0 - p))


def fit_mixture(z: np.ndarray, iterations: int = 200, tol: float = 1e-9) -> Mixture:
    """EM fit of two Gaussians to logit scores ``z`` (shape (N,), N >= 2), started at their 10th/90th percentiles."""
    z = np.asarray(z, dtype=np.float64)
    spread = float(np.std(z))
    var_floor = max((1e-3 * spread) ** 2, 1e-8)
    means = np.array([np.quantile(z, 0.1), np.quantile(z, 0.9)])
    var = np.full(2, max(spread**2, var_floor))
    weights = np.array([0.5, 0.5])
    last = -np.inf
    for _ in range(iterations):
        log_d = np.log(weights) - 0.5 * np.log(2 * np.pi * var) - 0.5 * (z[:, None] - means) ** 2 / var
        top = log_d.max(axis=1, keepdims=True)
        resp = np.exp(log_d - top)
        norm = resp.sum(axis=1, keepdims=True)
        loglik = float(np.sum(np.log(norm) + top))
        resp /= norm
        nk = resp.sum(axis=0) + 1e-12
        weights = nk / nk.sum()
        means = (resp * z[:, None]).sum(axis=0) / nk
        var = np.maximum((resp * (z[:, None] - means) ** 2).sum(axis=0) / nk, var_floor)
        if loglik - last < tol * max(abs(loglik), 1.0):
            break
        last = loglik
    order = np.argsort(means, kind="stable")
    return Mixture(weights=weights[order], means=means[order], sds=np.sqrt(var[order]))


def log_threshold(
    scores: np.ndarray, posterior: float = DEFAULT_POSTERIOR, share: float = DEFAULT_SHARE
) -> float | None:
    """The log's own threshold (rule 3 of the module docstring) from calibrated ``scores`` (shape (N,), in [0, 1]);
    None where the mixture gives none."""
    s = np.asarray(scores, dtype=np.float64)
    s = s[np.isfinite(s)]
    if s.size < _MIN_FIT or np.ptp(s) == 0:
        return None
    expected_good = float(np.mean(s))  # the monitor's own count of good matches, as a share of the log
    by_share = float(np.quantile(s, 1.0 - share * expected_good))
    by_mixture = _mixture_threshold(s, posterior)
    if by_mixture is None:
        # one mode only: all good or all wrong, and the scores cannot say which; the monitor's own verdict on the
        # log can: mostly good (mean probability >= 0.5) lets the share bound alone lower the threshold
        return by_share if expected_good >= 0.5 else None
    return max(by_mixture, by_share)


def _mixture_threshold(s: np.ndarray, posterior: float) -> float | None:
    """The lowest score of the run, from the top, that the upper mixture component claims at ``posterior``."""
    # A saturated network puts many scores on exactly the lowest (or highest) value the calibration gives: a point
    # mass EM would spend a component on. Those scores are plainly in the lower (upper) group; fit the rest.
    inner = s[(s > s.min()) & (s < s.max())]
    if inner.size < _MIN_FIT or np.ptp(inner) == 0:
        return None
    mix = fit_mixture(_logit(inner))
    z = np.sort(_logit(s))[::-1]
    ok = mix.upper_posterior(z) >= posterior
    ok &= z > mix.means[0]  # the far tail of a narrow upper component never makes a low score upper-like
    if not ok.any():
        return None
    first = int(np.argmax(ok))  # from the top, the first score the upper component claims ...
    run = int(np.argmin(ok[first:])) if not ok[first:].all() else ok.size - first  # ... and the run below it
    if run < _MIN_RUN:
        return None
    return float(1.0 / (1.0 + np.exp(-z[first + run - 1])))


def whole_log_threshold(
    scores: np.ndarray, trained: float, *, posterior: float = DEFAULT_POSTERIOR, floor: float = DEFAULT_FLOOR
) -> float:
    """The threshold of a whole log (rules 2-4 of the module docstring over every frame): what a smoother, which
    reads the whole log anyway, judges it by."""
    _check_posterior(posterior)
    th = log_threshold(scores, posterior)
    if th is None:
        return float(trained)
    return max(min(float(floor), float(trained)), min(th, float(trained)))


def _check_posterior(posterior: float) -> None:
    if not 0.5 <= posterior < 1.0:
        raise ConfigError(f"self-calibration: posterior must lie in [0.5, 1), got {posterior}")


def sequence_thresholds(
    scores: np.ndarray,
    trained: float,
    *,
    posterior: float = DEFAULT_POSTERIOR,
    floor: float = DEFAULT_FLOOR,
    min_frames: int = DEFAULT_MIN_FRAMES,
    refit_every: int = DEFAULT_REFIT_EVERY,
    stable: float = DEFAULT_STABLE,
) -> np.ndarray:
    """Per-frame acceptance thresholds of one log, causal (see the module docstring), shape (N,).

    Parameters
    ----------
    scores : ndarray, shape (N,)
        The monitor's calibrated scores in frame order.
    trained : float
        The monitor's own threshold.
    posterior, floor, min_frames, refit_every
        Rules 3, 4, 1 and 2 of the module docstring.
    """
    _check_posterior(posterior)
    if int(min_frames) < 2 or int(refit_every) < 1:
        raise ConfigError(
            f"self-calibration: min_frames >= 2 and refit_every >= 1 needed, got {min_frames}, {refit_every}"
        )
    s = np.asarray(scores, dtype=np.float64)
    out = np.full(s.shape[0], float(trained))
    lowest = min(float(floor), float(trained))
    current, previous = float(trained), None
    for c in range(int(min_frames), s.shape[0], int(refit_every)):
        th = log_threshold(s[:c], posterior)
        fitted = None if th is None else max(lowest, min(th, float(trained)))
        if fitted is not None and previous is not None and abs(fitted - previous) <= stable:
            current = fitted  # two fits in a row agree: the log's modes have settled
        previous = fitted
        out[c : c + int(refit_every)] = current
    return out
