"""Smooth random fields: Gaussian-smoothed white noise in one and two dimensions, periodic along the loop."""

from __future__ import annotations

import numpy as np

__all__: list[str] = []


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
