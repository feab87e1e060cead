"""Procedurally generated worlds: routes, rendered camera images, wheel odometry and ground truth.

A stand-in for the paper's Office and Campus data (Claxton et al. 2024, §IV): a closed route (an indoor loop of
corridors or an outdoor loop), a panoramic texture painted along it, and traverses that drive the route at
10 Hz and about 0.5 m/s with a small lateral deviation. Each frame's image is a crop of the panorama around the
camera's arc length along the route, shifted by its heading offset and zoomed by its lateral offset (closer to
the wall = larger), so neighbouring places look alike and distant ones differ. Both the reference and the query
traverse see the same world; the query sees it under a *condition*:

``normal``
    Slight lighting change, a few moved static objects, rare passers-by, sensor noise.
``adverse``
    Slowly changing lighting (time of day: gain and gamma), an uneven illumination field, many moved static
    objects, and bursts of glare, camera occlusion, dynamic objects and motion blur, with stronger noise.

Perceptual aliasing is built in: a share of the route consists of segment pairs, tens of metres apart, painted
identically (repeated corridor bays, identical façades), so most VPR failures are gross, as in the paper.

Everything is deterministic for ``(preset, seed)``: randomness comes only from :class:`numpy.random.Generator`
streams spawned from ``SeedSequence(seed, spawn_key=(preset, stream))``. A seed draws a whole world per preset
(route shape and appearance), and the four presets never share one. Within one seed, the reference traverse is
the same for both conditions, so ``normal`` and ``adverse`` differ only in the query.

Presets (route lengths from the paper): ``office`` ≈70 m and ``office-train`` ≈60 m indoor loops (tolerance
0.5 m), ``campus`` ≈160 m and ``campus-train`` ≈210 m outdoor loops (tolerance 1.0 m). ``corridor`` (120 m) and
``corridor-train`` (110 m) are the hard indoor world: two pairs of copied 20 m stretches cover two thirds of the
loop and the route starts inside one, so a wrong match lands on the copy and agrees with its neighbours; under the
adverse query about a third of HOG matches are in tolerance (docs/hard_world.md).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from vprfuse.angles import wrap_angle
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError
from vprfuse.fileio import atomic_file

__all__ = [
    "PRESETS",
    "CONDITIONS",
    "PresetSpec",
    "Route",
    "TraversePair",
    "preset_spec",
    "make_route",
    "make_pair",
    "dead_reckon",
    "simulate_wheel_odometry",
    "write_world",
]

PRESETS: tuple[str, ...] = ("office", "office-train", "campus", "campus-train", "corridor", "corridor-train")
CONDITIONS: tuple[str, ...] = ("normal", "adverse")

#: Rendered image size (rows, columns): grey, 32 x 64 like the Nordland thumbnails.
IMAGE_HW: tuple[int, int] = (32, 64)
_TEX_ROWS = 48  # panorama height: room for zoom-out and camera shake around the 32 rows shown
_HFOV_RAD = np.deg2rad(72.0)  # the paper's Occam camera
_FOCAL_PX = (IMAGE_HW[1] / 2) / np.tan(_HFOV_RAD / 2)
_T0_S = 1_700_000_000.0
_OPTICS_BLUR_PX = 1.5  # first stamp of a reference traverse (a plausible ROS time)


@dataclass(frozen=True)
class PresetSpec:
    """Geometry and appearance parameters of one preset (lengths in m, speeds in m/s).

    Attributes
    ----------
    name : str
    kind : str
        ``"office"`` (rectilinear corridor loop, indoor texture) or ``"campus"`` (smooth loop, outdoor texture).
    length_m : float
        Route length (one loop).
    tolerance_m : float
        VPR tolerance for labels (0.5 m indoor, 1.0 m outdoor, as in the paper).
    px_per_m : float
        Panorama resolution along the route; the 64-px image covers ``64 / px_per_m`` metres.
    wall_distance_m : float
        Distance of the painted surface from the route; sets how lateral offset zooms the view.
    lateral_sigma_m : tuple of float
        Standard deviation of the lateral deviation from the route, (reference, query).
    alias_fraction : float
        Share of the route covered by identically painted segment pairs (both members counted).
    alias_length_m : float
        Length of one aliased segment.
    alias_min_separation_m : float
        Least distance along the route between the two members of a pair.
    alias_at_start : bool
        Place the first pair so that the route starts 70-90 % of the way into one of its members.
    """

    name: str
    kind: str
    length_m: float
    tolerance_m: float
    px_per_m: float
    wall_distance_m: float
    lateral_sigma_m: tuple[float, float]
    alias_fraction: float
    alias_length_m: float
    alias_min_separation_m: float
    speed_mps: float = 0.5
    rate_hz: float = 10.0
    alias_at_start: bool = False


_SPECS: dict[str, PresetSpec] = {
    "office": PresetSpec("office", "office", 70.0, 0.5, 24.0, 1.83, (0.03, 0.08), 0.25, 5.0, 10.0),
    "office-train": PresetSpec("office-train", "office", 60.0, 0.5, 24.0, 1.83, (0.03, 0.08), 0.25, 5.0, 10.0),
    "campus": PresetSpec("campus", "campus", 160.0, 1.0, 12.0, 3.67, (0.06, 0.15), 0.25, 10.0, 20.0),
    "campus-train": PresetSpec("campus-train", "campus", 210.0, 1.0, 12.0, 3.67, (0.06, 0.15), 0.25, 10.0, 20.0),
    "corridor": PresetSpec(
        "corridor", "office", 120.0, 0.5, 24.0, 1.83, (0.03, 0.08), 0.67, 20.0, 30.0, alias_at_start=True
    ),
    "corridor-train": PresetSpec(
        "corridor-train", "office", 110.0, 0.5, 24.0, 1.83, (0.03, 0.08), 0.67, 20.0, 30.0, alias_at_start=True
    ),
}

# Condition parameters for the query traverse. Rates are events per minute; durations in seconds.
_CONDITION_PARAMS: dict[str, dict[str, Any]] = {
    "normal": {
        "gain": (0.92, 1.08),
        "gamma": (0.95, 1.05),
        "offset": 6.0,
        "illumination": 0.06,
        "shadows": 0.0,
        "changes_per_m": 0.05,
        "noise": 2.0,
        "events": {"dynamic": (0.6, (1.5, 3.0))},
    },
    "adverse": {
        "gain": (0.3, 1.4),
        "gamma": (0.65, 1.5),
        "offset": 18.0,
        "illumination": 0.3,
        "shadows": 0.45,
        "lateral_scale": 2.0,
        "changes_per_m": 0.5,
        "noise": 5.0,
        "events": {
            "glare": (3.0, (2.0, 5.0)),
            "occlusion": (2.0, (1.0, 3.0)),
            "dynamic": (4.0, (1.5, 4.0)),
            "blur": (2.0, (1.0, 3.0)),
        },
    },
}

# The reference traverse: the world as painted, nominal lighting, sensor noise only.
_REFERENCE: dict[str, Any] = {
    "gain": (1.0, 1.0),
    "gamma": (1.0, 1.0),
    "offset": 0.0,
    "illumination": 0.0,
    "shadows": 0.0,
    "changes_per_m": 0.0,
    "noise": 2.0,
    "events": {},
}


def preset_spec(preset: str) -> PresetSpec:
    """The :class:`PresetSpec` of ``preset``; :class:`~vprfuse.errors.ConfigError` for an unknown name."""
    try:
        return _SPECS[preset]
    except (KeyError, TypeError):
        expected = ", ".join(PRESETS)
        raise ConfigError(f"argument 'preset': unknown preset {preset!r}; expected one of {expected}") from None


def _rng(seed: int, preset: str, *stream: int) -> np.random.Generator:
    # One independent stream per purpose, so changing one component never shifts another's draws.
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(PRESETS.index(preset), *stream)))


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"argument 'seed': expected a non-negative integer, got {seed!r}")
    return int(seed)


# ---------------------------------------------------------------------------------------------------------------
# smooth random fields
def _smooth_noise(rng: np.random.Generator, n: int, corr: float, periodic: bool = False) -> np.ndarray:
    """Unit-variance Gaussian-smoothed noise of length ``n``, correlation length ``corr`` samples."""
    pad = 0 if periodic else int(3 * corr) + 1
    m = n + 2 * pad
    white = rng.standard_normal(m)
    gain = np.exp(-0.5 * (2 * np.pi * np.fft.rfftfreq(m) * max(corr, 1e-6)) ** 2)
    out = np.fft.irfft(np.fft.rfft(white) * gain, m)[pad : pad + n]
    # Normalise by the filter's expected output variance, not the sample's (which a long correlation makes tiny).
    full = np.exp(-0.5 * (2 * np.pi * np.fft.fftfreq(m) * max(corr, 1e-6)) ** 2)
    return out / np.sqrt(np.mean(full**2))


def _smooth_noise_2d(rng: np.random.Generator, shape: tuple[int, int], sigma: tuple[float, float]) -> np.ndarray:
    """Unit-variance 2-D smoothed noise, periodic along columns (the loop), shape ``(rows, cols)``."""
    rows, cols = shape
    pad = int(3 * sigma[0]) + 1
    white = rng.standard_normal((rows + 2 * pad, cols))
    fy = np.fft.fftfreq(rows + 2 * pad)[:, None]
    fx = np.fft.rfftfreq(cols)[None, :]
    kern = np.exp(-0.5 * ((2 * np.pi * fy * sigma[0]) ** 2 + (2 * np.pi * fx * sigma[1]) ** 2))
    out = np.fft.irfft2(np.fft.rfft2(white) * kern, s=white.shape)[pad : pad + rows]
    fx_full = np.fft.fftfreq(cols)[None, :]
    full = np.exp(-0.5 * ((2 * np.pi * fy * sigma[0]) ** 2 + (2 * np.pi * fx_full * sigma[1]) ** 2))
    return (out / np.sqrt(np.mean(full**2))).astype(np.float32)


# ---------------------------------------------------------------------------------------------------------------
# routes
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

    Office routes are rectilinear corridor loops (a rectangle with one corner notched out, corners rounded with
    ~0.5 m radius); campus routes are smooth star-shaped loops. The shape is scaled so one loop is ``length_m``
    (default: the preset's length).
    """
    spec = preset_spec(preset)
    seed = _check_seed(seed)
    length = spec.length_m if length_m is None else float(length_m)
    if not np.isfinite(length) or length < 10.0:
        raise ConfigError(f"argument 'length_m': expected a route length >= 10 m, got {length_m!r}")
    rng = _rng(seed, preset, 0)
    if spec.kind == "office":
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


# ---------------------------------------------------------------------------------------------------------------
# appearance
def _cols(c0: float, c1: float, n_cols: int) -> np.ndarray:
    return np.arange(int(np.floor(c0)), int(np.ceil(c1))) % n_cols


def _paint(img: np.ndarray, r0: int, r1: int, c0: float, c1: float, value: np.ndarray | float) -> None:
    r0, r1 = max(r0, 0), min(r1, img.shape[0])
    if r1 <= r0:
        return
    cols = _cols(c0, c1, img.shape[1])
    if len(cols):
        img[r0:r1, cols] = value if np.isscalar(value) else np.asarray(value)[: r1 - r0, : len(cols)]


def _blocky(rng: np.random.Generator, rows: int, cols: int, cell: int, amp: float) -> np.ndarray:
    """Random blocks of ``cell`` px (printed posters, window grids), zero mean, shape (rows, cols)."""
    small = rng.uniform(-amp, amp, size=(max(rows // cell + 1, 1), max(cols // cell + 1, 1)))
    return np.kron(small, np.ones((cell, cell)))[:rows, :cols]


def _office_panorama(rng: np.random.Generator, n_cols: int, ppm: float) -> np.ndarray:
    rows = _TEX_ROWS
    img = np.zeros((rows, n_cols), dtype=np.float32)
    ceil, floor = int(0.2 * rows), int(0.78 * rows)
    img[:ceil] = 200 + 8 * _smooth_noise(rng, n_cols, 2 * ppm, periodic=True)
    img[ceil:floor] = 140 + 22 * _smooth_noise(rng, n_cols, 4 * ppm, periodic=True)
    img[floor:] = 85 + 10 * _smooth_noise(rng, n_cols, 3 * ppm, periodic=True)
    img[floor - 1 : floor + 1] = 60  # skirting board
    pos = rng.uniform(0, 2) * ppm
    while pos < n_cols:  # ceiling lights
        _paint(img, 2, ceil - 2, pos, pos + 0.4 * ppm, 250.0)
        pos += rng.uniform(1.6, 2.6) * ppm
    pos = rng.uniform(0, 3) * ppm
    palette = (65.0, 95.0, 175.0, 120.0)
    while pos < n_cols:  # doors with dark frames and a handle
        width = 0.9 * ppm
        _paint(img, ceil + 2, floor, pos - 2, pos + width + 2, 45.0)
        _paint(img, ceil + 4, floor, pos, pos + width, palette[int(rng.integers(len(palette)))])
        hr = int(0.55 * rows)
        side = pos + (0.8 if rng.uniform() < 0.5 else 0.1) * width
        _paint(img, hr, hr + 2, side, side + 2, 230.0)
        pos += width + rng.uniform(1.5, 4.5) * ppm
    n_posters = rng.poisson(0.8 * n_cols / ppm)
    for _ in range(n_posters):  # posters and notice boards
        w = rng.uniform(0.25, 1.1) * ppm
        h = int(rng.uniform(0.15, 0.35) * rows)
        top = int(rng.integers(ceil + 2, max(floor - h - 2, ceil + 3)))
        c0 = rng.uniform(0, n_cols)
        content = rng.uniform(60, 230) + _blocky(rng, h, int(np.ceil(w)) + 1, int(rng.integers(2, 5)), 45.0)
        _paint(img, top, top + h, c0, c0 + w, content)
    return img


def _campus_panorama(rng: np.random.Generator, n_cols: int, ppm: float) -> np.ndarray:
    rows = _TEX_ROWS
    img = np.zeros((rows, n_cols), dtype=np.float32)
    r = np.arange(rows, dtype=np.float32)[:, None]
    sky = 215 + 10 * (r / rows) + 12 * _smooth_noise_2d(rng, (rows, n_cols), (4.0, 3 * ppm))
    ground_row = int(0.75 * rows)
    # Skyline: alternating buildings (flat roofs, window grids) and tree canopies (blobby).
    skyline = np.empty(n_cols)
    kind = np.empty(n_cols, dtype=np.int8)
    pos = 0
    while pos < n_cols:
        width = int(rng.uniform(4, 14) * ppm)
        is_tree = rng.uniform() < 0.45
        if is_tree:
            canopy = _smooth_noise(rng, min(width, n_cols - pos), 1.5 * ppm)
            skyline[pos : pos + width] = 0.3 * rows + 0.12 * rows * canopy
        else:
            skyline[pos : pos + width] = rng.uniform(0.08, 0.4) * rows
        kind[pos : pos + width] = is_tree
        pos += width
    img[:] = sky
    tree_tex = 95 + 30 * _smooth_noise_2d(rng, (rows, n_cols), (1.5, 1.5))
    build_base = np.repeat(_smooth_noise(rng, n_cols, 5 * ppm, periodic=True)[None], rows, axis=0)
    windows = _blocky(rng, rows, n_cols, 3, 1.0)
    grid = ((np.arange(rows)[:, None] % 5) < 3) & ((np.arange(n_cols)[None, :] % 6) < 3)
    build_tex = 150 + 25 * build_base + np.where(grid, 55 * windows, 0)
    above = r >= skyline[None, :]
    img = np.where(above & (kind[None, :] == 1), tree_tex, img)
    img = np.where(above & (kind[None, :] == 0), build_tex, img)
    ground = 115 + 12 * _smooth_noise_2d(rng, (rows, n_cols), (1.0, 1.0))
    img[ground_row:] = ground[ground_row:]
    img[ground_row : ground_row + 1] = 70  # kerb
    for _ in range(rng.poisson(0.25 * n_cols / ppm)):  # lamp posts, signs, bins
        c0 = rng.uniform(0, n_cols)
        top = int(rng.uniform(0.1, 0.6) * rows)
        _paint(img, top, ground_row + 2, c0, c0 + rng.uniform(1, 3), rng.uniform(30, 80))
        if rng.uniform() < 0.5:
            _paint(img, top, top + 5, c0 - 3, c0 + 6, rng.uniform(160, 250))
    return img.astype(np.float32)


def _alias_segments(rng: np.random.Generator, spec: PresetSpec, length_m: float) -> list[tuple[float, float, float]]:
    """Non-overlapping (source_m, dest_m, length_m) segment pairs to be painted identically."""
    seg = min(spec.alias_length_m, 0.4 * length_m)  # short routes (length_m override) get shorter copies
    n_pairs = int(round(spec.alias_fraction * length_m / (2 * seg)))
    min_sep = min(spec.alias_min_separation_m, 0.3 * length_m)
    taken: list[tuple[float, float]] = []
    pairs = []

    def free(a: float) -> bool:
        for b, ln in taken:
            d = (a - b) % length_m
            if d < ln + 1.0 or (length_m - d) < seg + 1.0:
                return False
        return True

    for k in range(200 * max(n_pairs, 1)):
        if len(pairs) >= n_pairs:
            break
        a = rng.uniform(0, length_m)
        if spec.alias_at_start and k == 0:
            a = length_m - rng.uniform(0.1, 0.3) * seg  # the route starts 70-90 % of the way into a copied stretch
        b = a + rng.uniform(min_sep, length_m - min_sep - seg)
        b %= length_m
        if free(a) and free(b) and (min((a - b) % length_m, (b - a) % length_m) >= min_sep):
            taken += [(a, seg), (b, seg)]
            pairs.append((a, b, seg))
    return pairs


def _apply_aliasing(img: np.ndarray, pairs: list[tuple[float, float, float]], ppm: float) -> None:
    n_cols = img.shape[1]
    ramp_px = 0.5 * ppm  # crossfade at each end, 0.5 m
    for a, b, seg in pairs:
        width = int(round(seg * ppm))
        src = _cols(a * ppm, a * ppm + width, n_cols)
        dst = _cols(b * ppm, b * ppm + width, n_cols)
        k = np.arange(len(src), dtype=np.float32)
        w = np.clip(np.minimum(k + 1, len(src) - k) / ramp_px, 0.0, 1.0)[None, :]
        img[:, dst] = w * img[:, src] + (1 - w) * img[:, dst]


@dataclass
class _World:
    spec: PresetSpec
    route: Route
    panorama: np.ndarray  # float32 (_TEX_ROWS, n_cols), periodic along columns
    alias_pairs: list[tuple[float, float, float]]


def _make_world(preset: str, seed: int, length_m: float | None) -> _World:
    spec = preset_spec(preset)
    route = make_route(preset, seed, length_m)
    rng = _rng(seed, preset, 1)
    n_cols = int(round(route.length_m * spec.px_per_m))
    draw = _office_panorama if spec.kind == "office" else _campus_panorama
    pano = draw(rng, n_cols, spec.px_per_m)
    pano += 14.0 * _smooth_noise_2d(rng, pano.shape, (2.0, 2.0))  # fine surface texture
    # Optics: soften the painted edges so a 0.05 m step (about one pixel) changes the view only a little.
    pad = int(4 * _OPTICS_BLUR_PX) + 1  # wrap-around padding: the loop has no seam
    wrapped = np.concatenate([pano[:, -pad:], pano, pano[:, :pad]], axis=1)
    pano = cv2.GaussianBlur(wrapped, (0, 0), sigmaX=_OPTICS_BLUR_PX, borderType=cv2.BORDER_REFLECT)[:, pad:-pad]
    pano = np.ascontiguousarray(pano)
    pairs = _alias_segments(_rng(seed, preset, 1, 1), spec, route.length_m)
    _apply_aliasing(pano, pairs, spec.px_per_m)
    return _World(spec=spec, route=route, panorama=pano, alias_pairs=pairs)


def _changed_panorama(
    world: _World, rng: np.random.Generator, shadow_rng: np.random.Generator, cond: dict[str, Any]
) -> np.ndarray:
    """The world as the query sees it: moved static objects and a different illumination field."""
    pano = world.panorama.copy()
    rows, n_cols = pano.shape
    ppm = world.spec.px_per_m
    for _ in range(rng.poisson(cond["changes_per_m"] * world.route.length_m)):
        w = rng.uniform(0.3, 1.2) * ppm
        h = int(rng.uniform(0.2, 0.45) * rows)
        bottom = int(rng.uniform(0.7, 0.95) * rows)
        c0 = rng.uniform(0, n_cols)
        content = rng.uniform(30, 220) + _blocky(rng, h, int(np.ceil(w)) + 1, int(rng.integers(2, 6)), 35.0)
        _paint(pano, bottom - h, bottom, c0, c0 + w, content)
    field = _smooth_noise_2d(rng, pano.shape, (rows / 3, 2.0 * ppm))
    pano *= np.exp(cond["illumination"] * field)
    if cond.get("shadows", 0.0) > 0:
        # Hard-edged shadows / light pools: a thresholded smooth field, so patch normalisation cannot undo them.
        edge = _smooth_noise_2d(shadow_rng, pano.shape, (rows / 4, 1.0 * ppm))
        pano *= 1.0 - cond["shadows"] * (1.0 / (1.0 + np.exp(-6.0 * (edge - 0.3))))
    return pano


# ---------------------------------------------------------------------------------------------------------------
# traverses
def _drive(
    route: Route, spec: PresetSpec, rng: np.random.Generator, s_start: float, s_end: float, lateral_sigma: float
) -> dict[str, np.ndarray]:
    """Arc length, lateral offset and poses at 10 Hz from ``s_start`` to ``s_end`` (m along the route)."""
    dt = 1.0 / spec.rate_hz
    n_max = int(np.ceil((s_end - s_start) / (0.3 * spec.speed_mps) / dt)) + 2
    speed = spec.speed_mps * (1.0 + 0.12 * _smooth_noise(rng, n_max, 4.0 / dt))
    speed = np.clip(speed, 0.6 * spec.speed_mps, 1.4 * spec.speed_mps)
    s = s_start + np.concatenate([[0.0], np.cumsum(speed[:-1] * dt)])
    n = int(np.searchsorted(s, s_end))
    s = s[:n]
    # Lateral deviation: smooth along the route (correlation ~4 m), so heading follows it gently.
    lat = lateral_sigma * _smooth_noise(rng, n, 4.0 / (spec.speed_mps * dt))
    centre, tangent_yaw = route.at(s)
    normal = np.column_stack([-np.sin(tangent_yaw), np.cos(tangent_yaw)])
    xy = centre + lat[:, None] * normal
    # Ground-truth heading = direction of travel (a wheeled robot does not slip sideways).
    d = np.gradient(xy, axis=0)
    yaw = wrap_angle(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))
    jitter = rng.uniform(-0.002, 0.002, size=n)
    times = np.arange(n) * dt + jitter
    return {"s": s, "lat": lat, "xy": xy, "yaw": yaw, "route_yaw": tangent_yaw, "times": times}


def simulate_wheel_odometry(
    gt_xyyaw: np.ndarray,
    rng: np.random.Generator,
    scale_error: float | None = None,
    yaw_scale_error: float | None = None,
    heading_drift_rad_per_m: float | None = None,
    step_noise: float = 0.02,
    yaw_noise_rad_per_sqrt_m: float = 0.002,
) -> tuple[np.ndarray, dict[str, float]]:
    """Integrate wheel odometry with realistic errors from ground-truth poses.

    Each step's body-frame motion ``(dx, dy, dyaw)`` between consecutive ground-truth poses is corrupted as
    ``dx' = dx (1 + k + e)``, ``dy' = dy (1 + k)``, ``dyaw' = dyaw (1 + k_yaw) + b |dx| + n`` and composed from
    the identity, so the odometry frame starts at (0, 0, 0) at the first frame.

    Parameters
    ----------
    gt_xyyaw : ndarray, shape (N, 3)
        Ground-truth poses (m, m, rad), map frame.
    rng : numpy.random.Generator
    scale_error : float, optional
        Distance scale error ``k``; default a random sign times U(0.01, 0.02) (wheel radius error 1-2 %).
    yaw_scale_error : float, optional
        Turn-rate scale error ``k_yaw``; default a random sign times U(0.01, 0.04) (skid steering).
    heading_drift_rad_per_m : float, optional
        Heading bias per metre driven ``b``; default a random sign times U(0.1, 0.4) deg/m.
    step_noise : float
        Relative standard deviation ``e`` of each step's distance (white; 2 %).
    yaw_noise_rad_per_sqrt_m : float
        Heading random walk ``n ~ N(0, (sigma sqrt|dx|)^2)``.

    Returns
    -------
    odom_xyyaw : ndarray, shape (N, 3)
        Odometry-frame poses (m, m, rad wrapped to [-pi, pi)).
    params : dict
        The error parameters drawn (``scale_error``, ``yaw_scale_error``, ``heading_drift_deg_per_m``).
    """
    gt = np.asarray(gt_xyyaw, dtype=np.float64)
    if gt.ndim != 2 or gt.shape[1] != 3 or len(gt) < 1:
        raise ConfigError(f"argument 'gt_xyyaw': expected shape (N, 3) with N >= 1, got {gt.shape}")

    def signed(lo: float, hi: float) -> float:
        return float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi))

    k = signed(0.01, 0.02) if scale_error is None else float(scale_error)
    k_yaw = signed(0.01, 0.04) if yaw_scale_error is None else float(yaw_scale_error)
    b = signed(np.deg2rad(0.1), np.deg2rad(0.4)) if heading_drift_rad_per_m is None else float(heading_drift_rad_per_m)
    dxy = np.diff(gt[:, :2], axis=0)
    c, s = np.cos(gt[:-1, 2]), np.sin(gt[:-1, 2])
    dx = c * dxy[:, 0] + s * dxy[:, 1]
    dy = -s * dxy[:, 0] + c * dxy[:, 1]
    dyaw = wrap_angle(np.diff(gt[:, 2]))
    m = len(dx)
    dx_o = dx * (1.0 + k + step_noise * rng.standard_normal(m))
    dy_o = dy * (1.0 + k)
    yaw_walk = yaw_noise_rad_per_sqrt_m * np.sqrt(np.abs(dx)) * rng.standard_normal(m)
    dyaw_o = dyaw * (1.0 + k_yaw) + b * np.abs(dx) + yaw_walk
    odom = dead_reckon(np.column_stack([dx_o, dy_o, dyaw_o]))
    return odom, {"scale_error": k, "yaw_scale_error": k_yaw, "heading_drift_deg_per_m": float(np.rad2deg(b))}


def dead_reckon(steps: np.ndarray, origin: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Odometry poses from body-frame steps: each step composed onto the pose before it, from ``origin``.

    Parameters
    ----------
    steps : ndarray, shape (M, 3)
        Body-frame steps ``(dx m, dy m, dyaw rad)``, each in the frame of the pose it starts from.
    origin : sequence of 3 float
        The first pose ``(x m, y m, yaw rad)``.

    Returns
    -------
    ndarray, shape (M + 1, 3)
        Poses ``(x m, y m, yaw rad)``, yaw wrapped to [-pi, pi). Headings are summed unwrapped before the
        positions are integrated, so a long drive accumulates no wrapping error.
    """
    steps = np.asarray(steps, dtype=np.float64)
    yaw = origin[2] + np.concatenate([[0.0], np.cumsum(steps[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    x = origin[0] + np.concatenate([[0.0], np.cumsum(c * steps[:, 0] - s * steps[:, 1])])
    y = origin[1] + np.concatenate([[0.0], np.cumsum(s * steps[:, 0] + c * steps[:, 1])])
    return np.column_stack([x, y, wrap_angle(yaw)])


def _schedule(
    rng: np.random.Generator, times: np.ndarray, events: dict[str, tuple[float, tuple[float, float]]]
) -> list[tuple[str, int, int]]:
    """Poisson event bursts: (kind, first frame, end frame) for each event kind's rate per minute."""
    out = []
    t_end = float(times[-1]) if len(times) else 0.0
    for kind, (rate_per_min, (dmin, dmax)) in events.items():
        t = rng.exponential(60.0 / rate_per_min)
        while t < t_end:
            dur = rng.uniform(dmin, dmax)
            i0, i1 = np.searchsorted(times, [t, t + dur])
            out.append((kind, int(i0), int(i1)))
            t += dur + rng.exponential(60.0 / rate_per_min)
    return out


def _render(
    pano: np.ndarray, spec: PresetSpec, s: np.ndarray, lat: np.ndarray, dyaw: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Float32 images ``(N, 32, 64)``: crops of ``pano`` around each pose (no condition, no noise)."""
    h, w = IMAGE_HW
    rows, n_cols = pano.shape
    margin = 2 * w
    padded = np.ascontiguousarray(np.concatenate([pano[:, -margin:], pano, pano[:, :margin]], axis=1))
    n = len(s)
    shake = 0.4 * rng.standard_normal((n, 2))  # camera vibration, pixels
    cx = margin + np.mod(s * spec.px_per_m, n_cols) + _FOCAL_PX * np.tan(dyaw) + shake[:, 0]
    cy = rows / 2 + shake[:, 1]
    zoom = spec.wall_distance_m / np.maximum(spec.wall_distance_m - lat, 0.2 * spec.wall_distance_m)
    out = np.empty((n, h, w), dtype=np.float32)
    for i in range(n):
        z = zoom[i]
        mat = np.array([[z, 0.0, w / 2 - z * cx[i]], [0.0, z, h / 2 - z * cy[i]]], dtype=np.float64)
        out[i] = cv2.warpAffine(padded, mat, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out


def _apply_condition(
    imgs: np.ndarray, times: np.ndarray, cond: dict[str, Any], rngs: Sequence[np.random.Generator]
) -> tuple[np.ndarray, list[tuple[str, int, int]]]:
    """Lighting, event bursts and sensor noise on float images (in place); returns uint8 images and events."""
    n, h, w = imgs.shape
    rng, ev_rng, noise_rng = rngs
    # Slow lighting drift over the traverse (time of day), correlation ~1/3 of the traverse.
    corr = max(n / 3.0, 1.0)

    def drift(lo_hi: tuple[float, float]) -> np.ndarray:
        u = 0.5 + 0.5 * np.tanh(_smooth_noise(rng, n, corr))
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u

    gain = drift(cond["gain"])
    gamma = drift(cond["gamma"])
    offset = cond["offset"] * _smooth_noise(rng, n, corr)
    x = np.clip(imgs, 0, 255) / 255.0
    imgs[:] = 255.0 * x ** gamma[:, None, None] * gain[:, None, None] + offset[:, None, None]
    rng = ev_rng
    events = _schedule(rng, times, cond["events"])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for kind, i0, i1 in events:
        m = i1 - i0
        if m <= 0:
            continue
        seg = imgs[i0:i1]
        if kind == "glare":
            amp = rng.uniform(150, 300)
            sig = rng.uniform(6, 18)
            x0 = np.linspace(rng.uniform(0, w), rng.uniform(0, w), m)
            y0 = rng.uniform(0, h / 2)
            blob = np.exp(-((xx[None] - x0[:, None, None]) ** 2 + (yy[None] - y0) ** 2) / (2 * sig**2))
            seg += amp * blob
        elif kind == "occlusion":
            frac = rng.uniform(0.35, 0.8)
            cols = int(frac * w)
            tone = rng.uniform(10, 60)
            if rng.uniform() < 0.5:
                seg[:, :, :cols] = tone + 4 * rng.standard_normal((m, h, cols))
            else:
                seg[:, :, w - cols :] = tone + 4 * rng.standard_normal((m, h, cols))
        elif kind == "dynamic":
            ow = int(rng.uniform(10, 26))
            oh = int(rng.uniform(18, h + 1))
            tex = rng.uniform(30, 220) + _blocky(rng, oh, ow, int(rng.integers(2, 5)), 40.0)
            start, stop = (-ow, w) if rng.uniform() < 0.5 else (w, -ow)
            x0 = np.linspace(start, stop, m).astype(int)
            top = h - oh
            for j in range(m):
                a, b = max(x0[j], 0), min(x0[j] + ow, w)
                if b > a:
                    seg[j, top:, a:b] = tex[:, a - x0[j] : b - x0[j]]
        elif kind == "blur":
            k = int(rng.integers(3, 6)) * 2 + 1
            for j in range(m):
                seg[j] = cv2.blur(seg[j], (k, 1))
    imgs += cond["noise"] * noise_rng.standard_normal(imgs.shape, dtype=np.float32)
    return np.clip(np.rint(imgs), 0, 255).astype(np.uint8), events


@dataclass(frozen=True)
class TraversePair:
    """A reference traverse and a query traverse of the same route.

    Attributes
    ----------
    reference, query : Traverse
        Both with images, odometry and map-frame ground truth.
    tolerance_m : float
        In-tolerance radius for labels (docs/paper.md §2: reference-to-reference error ``<=`` this).
    preset : str
        ``"office"``, ..., or ``"nordland"`` for :func:`vprfuse.datasets.public.load_nordland_pair`.
    condition : str
        The query's condition (``"normal"``/``"adverse"``, or the seasons for Nordland).
    """

    reference: Traverse
    query: Traverse
    tolerance_m: float
    preset: str
    condition: str

    @property
    def name(self) -> str:
        return f"{self.preset}-{self.condition}"


def _traverse(
    world: _World,
    pano: np.ndarray,
    seed: int,
    stream: int,
    role: str,
    s_range: tuple[float, float],
    cond_name: str,
    cond: dict[str, Any],
    t0: float,
    meta: dict[str, Any],
) -> Traverse:
    spec = world.spec
    rng = [_rng(seed, spec.name, stream, k) for k in range(6)]
    # Adverse queries swerve more (around obstacles and people): condition "lateral_scale".
    lat_sigma = spec.lateral_sigma_m[0 if role == "reference" else 1] * cond.get("lateral_scale", 1.0)
    drive = _drive(world.route, spec, rng[0], s_range[0], s_range[1], lat_sigma)
    gt = np.column_stack([drive["xy"], drive["yaw"]])
    odom, odom_params = simulate_wheel_odometry(gt, rng[1])
    dyaw = wrap_angle(drive["yaw"] - drive["route_yaw"]) + np.deg2rad(0.3) * rng[2].standard_normal(len(gt))
    imgs = _render(pano, spec, drive["s"], drive["lat"], dyaw, rng[2])
    images, events = _apply_condition(imgs, drive["times"], cond, rng[3:6])
    metadata = dict(meta)
    metadata.update(
        {
            "source": f"synthetic:{spec.name}/{cond_name}/{role}",
            "role": role,
            "condition": cond_name,
            "rate_hz": spec.rate_hz,
            "odometry_error": odom_params,
            "image_encoding": "mono8",
            "events": [[k, i0, i1] for k, i0, i1 in events],
            "start_arclength_m": float(drive["s"][0]),
        }
    )
    return Traverse(times_s=t0 + drive["times"], odom_xyyaw=odom, gt_xyyaw=gt, images=images, metadata=metadata)


def make_pair(
    preset: str, condition: str = "normal", seed: int = 0, length_m: float | None = None, descriptor: Any = None
) -> TraversePair:
    """Generate a reference traverse and a query traverse of one synthetic world.

    Parameters
    ----------
    preset : str
        One of :data:`PRESETS`.
    condition : str
        One of :data:`CONDITIONS`; applied to the query only. The reference is recorded under the nominal
        (``normal``) condition.
    seed : int
        Non-negative; same seed, same arrays.
    length_m : float, optional
        Override the route length (m, >= 10) for quick experiments; default the preset's.
    descriptor : str or ImageDescriptor, optional
        When given (e.g. ``"sad"``), fill both traverses' ``descriptors`` with it.

    Returns
    -------
    TraversePair
        Reference (from arc length 0 to the end of the loop) and query (starting 0.2-1.5 m in, stopping 1-3 m
        short of the loop's end), 10 Hz, ~0.5 m/s, uint8 ``(N, 32, 64)`` grey images, wheel odometry and
        ground truth. ``metadata`` records preset, seed, route length, tolerance, odometry error parameters,
        the aliased segments and the query's condition events.
    """
    spec = preset_spec(preset)
    if condition not in CONDITIONS:
        expected = ", ".join(CONDITIONS)
        raise ConfigError(f"argument 'condition': unknown condition {condition!r}; expected one of {expected}")
    seed = _check_seed(seed)
    world = _make_world(preset, seed, length_m)
    length = world.route.length_m
    meta = {
        "preset": preset,
        "seed": seed,
        "route_length_m": length,
        "tolerance_m": spec.tolerance_m,
        "alias_segments_m": [list(p) for p in world.alias_pairs],
    }
    ref_range = (0.0, length - 0.25)
    reference = _traverse(world, world.panorama, seed, 2, "reference", ref_range, "reference", _REFERENCE, _T0_S, meta)
    stream = 3 + CONDITIONS.index(condition)
    cond = _CONDITION_PARAMS[condition]
    q_pano = _changed_panorama(world, _rng(seed, preset, stream, 10), _rng(seed, preset, stream, 11), cond)
    q_rng = _rng(seed, preset, stream, 12)
    s_range = (q_rng.uniform(0.2, 1.5), length - q_rng.uniform(1.0, 3.0))
    t0 = _T0_S + 86_400.0 * (1 + CONDITIONS.index(condition))
    query = _traverse(world, q_pano, seed, stream, "query", s_range, condition, cond, t0, meta)
    if descriptor is not None:
        from vprfuse.datasets.descriptors import get_descriptor

        desc = get_descriptor(descriptor)
        for tr in (reference, query):
            tr.descriptors = desc.compute(tr.images)
            tr.metadata["descriptor"] = desc.name
    return TraversePair(reference, query, tolerance_m=spec.tolerance_m, preset=preset, condition=condition)


_BAG_SUFFIX = {"ros1": ".bag", "ros2-sqlite": "", "ros2-mcap": ""}


def write_world(
    out_dir: str | os.PathLike[str],
    format: str = "ros1",
    seed: int = 0,
    presets: Sequence[str] = PRESETS,
    conditions: Sequence[str] = CONDITIONS,
    image_format: str = "raw",
    length_m: float | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> list[Path]:
    """Write synthetic traverses as bag logs, plus ``manifest.json`` describing the pairs.

    For each preset one reference bag ``<preset>_reference`` (shared by the conditions) and one query bag per
    condition ``<preset>_<condition>_query`` are written with :func:`vprfuse.datasets.bags.write_bag` on its default
    topics (``/camera/image_raw`` mono8, ``/odom`` wheel odometry, ``/ground_truth/odom`` map-frame ground
    truth). ROS1 bags end in ``.bag``; ROS2 bags are folders.

    Parameters
    ----------
    out_dir : path-like
        Created if missing.
    format : {"ros1", "ros2-sqlite", "ros2-mcap"}
    seed : int
    presets, conditions : sequence of str
        Subsets of :data:`PRESETS` and :data:`CONDITIONS`.
    image_format : {"raw", "compressed"}
        Raw ``sensor_msgs/Image`` or lossless PNG ``sensor_msgs/CompressedImage``.
    length_m : float, optional
        Route length override (see :func:`make_pair`).
    overwrite : bool
        Replace existing bags of the same names.
    progress : bool
        Show a tqdm bar over the pairs.

    Returns
    -------
    list of Path
        The written bags, in manifest order. ``out_dir/manifest.json`` (written atomically) lists
        ``{"preset", "condition", "reference", "query", "tolerance_m", "route_length_m"}`` per pair with paths
        relative to ``out_dir``, plus ``seed``, ``format``, ``image_format`` and the topics.
    """
    from vprfuse.datasets.bags import BagTopics, write_bag  # lazy: only this function needs rosbags

    if format not in _BAG_SUFFIX:
        raise ConfigError(f"argument 'format': expected one of {', '.join(_BAG_SUFFIX)}, got {format!r}")
    if image_format not in ("raw", "compressed"):
        raise ConfigError(f"argument 'image_format': expected 'raw' or 'compressed', got {image_format!r}")
    presets = [presets] if isinstance(presets, str) else list(presets)
    conditions = [conditions] if isinstance(conditions, str) else list(conditions)
    for p in presets:
        preset_spec(p)
    for c in conditions:
        if c not in CONDITIONS:
            raise ConfigError(
                f"argument 'conditions': unknown condition {c!r}; expected one of {', '.join(CONDITIONS)}"
            )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    topics = BagTopics()
    suffix = _BAG_SUFFIX[format]
    written: list[Path] = []
    entries = []
    jobs = [(p, c) for p in presets for c in conditions]
    for preset, condition in tqdm(jobs, desc="synthetic world", unit="pair", disable=not progress):
        pair = make_pair(preset, condition, seed, length_m=length_m)
        ref_path = out / f"{preset}_reference{suffix}"
        if ref_path not in written:
            written.append(
                write_bag(
                    pair.reference,
                    ref_path,
                    format=format,
                    topics=topics,
                    image_format=image_format,
                    overwrite=overwrite,
                )
            )
        q_path = write_bag(
            pair.query,
            out / f"{preset}_{condition}_query{suffix}",
            format=format,
            topics=topics,
            image_format=image_format,
            overwrite=overwrite,
        )
        written.append(q_path)
        entries.append(
            {
                "preset": preset,
                "condition": condition,
                "reference": ref_path.name,
                "query": q_path.name,
                "tolerance_m": pair.tolerance_m,
                "route_length_m": pair.reference.metadata["route_length_m"],
            }
        )
    manifest = {
        "format": "vprfuse-synthetic-world/1",
        "seed": int(seed),
        "bag_format": format,
        "image_format": image_format,
        "rate_hz": 10.0,
        "topics": {"image": topics.image, "odom": topics.odom, "gt": topics.gt},
        "pairs": entries,
    }
    with atomic_file(out / "manifest.json") as tmp:
        tmp.write_text(json.dumps(manifest, indent=2))
    return written
