"""The synthetic worlds' presets (route geometry and appearance per world) and their seeded random streams."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vprfuse.errors import ConfigError

__all__ = ["CONDITIONS", "HELD_OUT_PRESETS", "IMAGE_HW", "PRESETS", "PresetSpec", "preset_spec"]

#: The demo's worlds: training and tuning material.
PRESETS: tuple[str, ...] = ("office", "office-train", "campus", "campus-train", "corridor", "corridor-train")
#: Worlds of a look no default was tuned on (a warehouse: racking, boxes, floor markings), for held-out evidence.
HELD_OUT_PRESETS: tuple[str, ...] = ("warehouse",)
CONDITIONS: tuple[str, ...] = ("normal", "adverse")

#: Rendered image size (rows, columns): grey, 32 x 64 like the Nordland thumbnails.
IMAGE_HW: tuple[int, int] = (32, 64)


@dataclass(frozen=True)
class PresetSpec:
    """Geometry and appearance parameters of one preset (lengths in m, speeds in m/s).

    Attributes
    ----------
    name : str
    kind : str
        ``"office"`` (rectilinear corridor loop, indoor texture), ``"campus"`` (smooth loop, outdoor texture) or
        ``"warehouse"`` (rectilinear loop along racking).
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
    "warehouse": PresetSpec("warehouse", "warehouse", 90.0, 0.5, 24.0, 1.83, (0.03, 0.08), 0.25, 6.0, 12.0),
}


def preset_spec(preset: str) -> PresetSpec:
    """The :class:`PresetSpec` of ``preset``; :class:`~vprfuse.errors.ConfigError` for an unknown name."""
    try:
        return _SPECS[preset]
    except (KeyError, TypeError):
        expected = ", ".join(PRESETS + HELD_OUT_PRESETS)
        raise ConfigError(f"argument 'preset': unknown preset {preset!r}; expected one of {expected}") from None


def _rng(seed: int, preset: str, *stream: int) -> np.random.Generator:
    # One independent stream per purpose, so changing one component never shifts another's draws.
    index = (PRESETS + HELD_OUT_PRESETS).index(preset)  # held-out worlds come last: the others' streams stay
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, *stream)))


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"argument 'seed': expected a non-negative integer, got {seed!r}")
    return int(seed)
