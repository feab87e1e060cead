"""Route geometry: closed loops (rectilinear corridors indoors, smooth star shapes outdoors) sampled by arc length."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vprfuse.angles import wrap_angle
from vprfuse.datasets.synthetic.presets import _check_seed, _rng, preset_spec
from vprfuse.errors import ConfigError

__all__ = ["Route", "make_route"]


@dataclass(frozen=True)
class Route:
    """A closed route sampled densely by arc length.

    Attributes
    ----------
    s_m : ndarray, shape (M,)
        Arc length of each sample, ``0 <= s < length_m``, evenly spaced.
    xy : ndarray, shape (M, 2)
        Map-frame positions, metres.
    yaw_rad : ndarray, shape (M,)
        Tangent direction, unwrapped, radians.
    length_m : float
    """

    s_m: np.ndarray
    xy: np.ndarray
    yaw_rad: np.ndarray
    length_m: float

    def at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(N, 2)`` and tangent yaw ``(N,)`` (wrapped to [-pi, pi)) at arc lengths ``s_m`` (mod length)."""
        s = np.mod(np.asarray(s_m, dtype=np.float64), self.length_m)
        step = self.s_m[1] - self.s_m[0]
        i = np.floor(s / step).astype(np.int64)
        w = (s / step - i)[:, None]
        j = (i + 1) % len(self.s_m)
        i %= len(self.s_m)
        xy = self.xy[i] * (1 - w) + self.xy[j] * w
        # np.angle rounds unlike wrap_angle; a world's arrays (and the figures measured on them) stay as seeded
        dyaw = np.angle(np.exp(1j * (self.yaw_rad[j] - self.yaw_rad[i])))
        yaw = self.yaw_rad[i] + w[:, 0] * dyaw
        return xy, wrap_angle(yaw)


def _resample_closed(poly: np.ndarray, step_m: float) -> np.ndarray:
    """Evenly spaced points (spacing ~``step_m``) along a closed polygon ``(K, 2)``."""
    closed = np.vstack([poly, poly[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(round(s[-1] / step_m)), 8)
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


def make_route(preset: str, seed: int = 0, length_m: float | None = None) -> Route:
    """The closed route of ``preset`` for ``seed`` (start at arc length 0).

    Office and warehouse routes are rectilinear corridor loops (a rectangle with one corner notched out, corners
    rounded with ~0.5 m radius); campus routes are smooth star-shaped loops. The shape is scaled so one loop is
    ``length_m`` (default: the preset's length).
    """
    spec = preset_spec(preset)
    seed = _check_seed(seed)
    length = spec.length_m if length_m is None else float(length_m)
    if not np.isfinite(length) or length < 10.0:
        raise ConfigError(f"argument 'length_m': expected a route length >= 10 m, got {length_m!r}")
    rng = _rng(seed, preset, 0)
    if spec.kind in ("office", "warehouse"):
        aspect = rng.uniform(1.2, 2.2)
        h = 1.0
        w = aspect
        nw, nh = rng.uniform(0.25, 0.5) * w, rng.uniform(0.25, 0.5) * h
        poly = np.array([[0, 0], [w, 0], [w, h - nh], [w - nw, h - nh], [w - nw, h], [0, h]], dtype=np.float64)
        corner_sigma = 0.02  # of the perimeter (~0.5 m on 70 m after scaling)
    else:
        theta = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        r = np.ones_like(theta)
        for k in (2, 3, 4):
            r += rng.uniform(0.0, 0.12) * np.cos(k * theta + rng.uniform(0, 2 * np.pi))
        poly = np.column_stack([r * np.cos(theta), rng.uniform(0.6, 1.0) * r * np.sin(theta)])
        corner_sigma = 0.004
    perimeter = float(np.sum(np.linalg.norm(np.diff(np.vstack([poly, poly[:1]]), axis=0), axis=1)))
    pts = _resample_closed(poly / perimeter, 1.0 / 4000)  # unit-perimeter loop, 4000 samples
    # Circular Gaussian smoothing rounds the corners.
    kern_n = len(pts)
    f = np.fft.fftfreq(kern_n)[:, None]
    smooth = np.exp(-0.5 * (2 * np.pi * f * corner_sigma * kern_n) ** 2)
    pts = np.real(np.fft.ifft(np.fft.fft(pts, axis=0) * smooth, axis=0))
    pts = _resample_closed(pts, 1.0 / 4000)
    perim = float(np.sum(np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)))
    pts = pts * (length / perim)
    # Random placement in the map frame, start at the origin's neighbourhood.
    rot = rng.uniform(-np.pi, np.pi)
    c, s_ = np.cos(rot), np.sin(rot)
    pts = (pts - pts[0]) @ np.array([[c, s_], [-s_, c]]) + rng.uniform(-5.0, 5.0, size=2)
    step = 0.01
    xy = _resample_closed(pts, step)
    n = len(xy)
    s_m = np.arange(n) * (length / n)
    d = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return Route(s_m=s_m, xy=xy, yaw_rad=yaw, length_m=length)
