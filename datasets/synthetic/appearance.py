"""Appearance: the panorama painted along a route (corridor walls, a campus skyline or warehouse racking) and its
perceptual aliasing (segment pairs painted identically), softened by the camera's optics."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vprfuse.datasets.synthetic.fields import _smooth_noise, _smooth_noise_2d
from vprfuse.datasets.synthetic.presets import PresetSpec, _rng, preset_spec
from vprfuse.datasets.synthetic.routes import Route, make_route

__all__: list[str] = []

_TEX_ROWS = 48  # panorama height: room for zoom-out and camera shake around the 32 rows shown
_OPTICS_BLUR_PX = 1.5  # Gaussian blur of the painted panorama (pixels)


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


def _warehouse_panorama(rng: np.random.Generator, n_cols: int, ppm: float) -> np.ndarray:
    """Pallet racking seen across an aisle: dark roof, bays between uprights, beam levels holding boxes and pallets
    of random size and shade (some bays empty), a concrete floor with a painted lane line."""
    rows = _TEX_ROWS
    img = np.zeros((rows, n_cols), dtype=np.float32)
    roof, floor = int(0.12 * rows), int(0.82 * rows)
    img[:roof] = 55 + 10 * _smooth_noise(rng, n_cols, 6 * ppm, periodic=True)
    img[roof:floor] = 70 + 12 * _smooth_noise(rng, n_cols, 3 * ppm, periodic=True)  # shadowed back of the racks
    img[floor:] = 150 + 8 * _smooth_noise(rng, n_cols, 5 * ppm, periodic=True)
    img[floor + 3 : floor + 5] = 225  # lane line
    levels = np.linspace(roof + 2, floor, 4).astype(int)  # beam heights, top to floor
    pos = rng.uniform(0, 1.5) * ppm
    while pos < n_cols:
        bay = rng.uniform(2.2, 3.4) * ppm
        for top, bottom in zip(levels[:-1], levels[1:], strict=True):
            if rng.uniform() < 0.15:
                continue  # an empty shelf
            c = pos + 3
            while c < pos + bay - 3:
                w = rng.uniform(0.3, 1.2) * ppm
                h = int(rng.uniform(0.4, 0.95) * (bottom - top - 1))
                shade = rng.choice(np.array([110.0, 135.0, 160.0, 185.0, 210.0])) + rng.uniform(-12, 12)
                _paint(img, bottom - h, bottom - 1, c, min(c + w, pos + bay - 3), shade)
                if rng.uniform() < 0.3:  # a label on the box
                    _paint(img, bottom - h + 1, bottom - h + 3, c + 2, c + 5, 245.0)
                c += w + rng.uniform(0.05, 0.4) * ppm
            _paint(img, bottom - 1, bottom + 1, pos, pos + bay, 200.0)  # beam
        _paint(img, roof, floor + 1, pos - 2, pos + 2, 35.0)  # upright
        pos += bay
    return img


def _alias_segments(rng: np.random.Generator, spec: PresetSpec, length_m: float) -> list[tuple[float, float, float]]:
    """Non-overlapping (source_m, dest_m, length_m) segment pairs to be painted identically."""
    seg = min(spec.alias_length_m, 0.4 * length_m)  # short routes (length_m override) get shorter copies
    n_pairs = int(round(spec.alias_fraction * length_m / (2 * seg)))
    min_sep = min(spec.alias_min_separation_m, 0.3 * length_m)
    taken: list[tuple[float, float]] = []
    pairs: list[tuple[float, float, float]] = []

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
    draw = {"office": _office_panorama, "campus": _campus_panorama, "warehouse": _warehouse_panorama}[spec.kind]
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
