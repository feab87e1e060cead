"""Conditions: how the query sees the world (moved objects, illumination, lighting drift, glare, occlusion, passers-by,
motion blur, sensor noise), and the reference's nominal condition."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from vprfuse.datasets.synthetic.appearance import _blocky, _paint, _World
from vprfuse.datasets.synthetic.fields import _smooth_noise, _smooth_noise_2d

__all__: list[str] = []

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
