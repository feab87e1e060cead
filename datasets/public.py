"""Loaders for the real public data kept in ``../shared/data`` (never shipped with the project)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vprfuse.errors import ConfigError, DataError

if TYPE_CHECKING:
    from vprfuse.datasets.synthetic import TraversePair

#: Environment variable that overrides where the shared data lives.
DATA_ENV = "VPRFUSE_SHARED_DATA"


def shared_data_root() -> Path:
    """Where the public data is expected: ``$VPRFUSE_SHARED_DATA`` or ``<project>/../shared/data``."""
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def _require(path: Path, what: str) -> Path:
    if not path.exists():
        raise DataError(f"{path}: {what} not found; set {DATA_ENV} to the folder holding the shared data")
    return path


@dataclass(frozen=True)
class SpedTestScores:
    """One VPR technique's real output on SPEDTest (VPR-Bench), as distances.

    Attributes
    ----------
    technique : str
    distances : ndarray, shape (n_query, n_ref), float64
        ``(s_max - s) / (s_max - s_min)`` with s_max and s_min taken over the technique's whole similarity
        matrix: an affine map, so each query's ranking and the relative spread across queries are kept, the best
        match is the argmin, and every technique lands on [0, 1] despite its own similarity scale.
    correct : ndarray of bool, shape (n_query, n_ref)
        Ground truth: which references are a correct match for each query.
    """

    technique: str
    distances: np.ndarray
    correct: np.ndarray

    @property
    def match_index(self) -> np.ndarray:
        """Best match per query (argmin distance, first index on ties), shape (n_query,)."""
        return np.argmin(self.distances, axis=1)

    @property
    def labels(self) -> np.ndarray:
        """1 where the best match is a correct one, shape (n_query,), int64."""
        q = np.arange(self.distances.shape[0])
        return self.correct[q, self.match_index].astype(np.int64)


def spedtest_techniques(root: Path | None = None) -> list[str]:
    """Names of the SPEDTest techniques available under ``root`` (default :func:`shared_data_root`)."""
    folder = _require((root or shared_data_root()) / "vprbench" / "spedtest", "VPR-Bench SPEDTest folder")
    return sorted(p.stem for p in folder.glob("*.npz"))


def load_spedtest(technique: str, root: Path | None = None) -> SpedTestScores:
    """Load one technique's SPEDTest similarity matrix and ground truth, converted to distances."""
    folder = (root or shared_data_root()) / "vprbench" / "spedtest"
    path = _require(folder / f"{technique}.npz", f"SPEDTest scores for technique {technique!r}")
    with np.load(path, allow_pickle=False) as z:
        sim = z["similarity"].astype(np.float64)
        correct = z["correct"].astype(bool)
    if sim.shape != correct.shape or sim.ndim != 2:
        raise DataError(f"{path}: fields 'similarity' {sim.shape} and 'correct' {correct.shape} must match")
    lo, hi = float(np.min(sim)), float(np.max(sim))
    dist = (hi - sim) / (hi - lo) if hi > lo else np.zeros_like(sim)
    return SpedTestScores(technique=technique, distances=dist, correct=correct)


# ---- Nordland (real appearance, synthetic poses) ----
_NORDLAND_T0_S = 1_700_000_000.0


def nordland_places(root: Path | None = None, reference: str = "summer", query: str = "winter") -> list[str]:
    """Sorted image file names present in both seasons' folders (the same name is the same place)."""
    folder = _require((root or shared_data_root()) / "nordland", "Nordland folder")
    ref_dir = _require(folder / reference, f"Nordland season folder {reference!r}")
    qry_dir = _require(folder / query, f"Nordland season folder {query!r}")
    names = sorted({p.name for p in ref_dir.glob("*.png")} & {p.name for p in qry_dir.glob("*.png")})
    if not names:
        raise DataError(f"{folder}: no image names common to seasons {reference!r} and {query!r} (*.png)")
    return names


def _read_grey(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DataError(f"{path}: cannot decode image (expected a PNG)")
    return img


def load_nordland_pair(
    n_places: int | None = None,
    spacing_m: float = 1.0,
    reference: str = "summer",
    query: str = "winter",
    root: Path | None = None,
    start: int = 0,
    rate_hz: float = 10.0,
    seed: int = 0,
    odometry: Mapping[str, float] | None = None,
) -> TraversePair:
    """The Nordland images of two seasons laid along a synthetic route: real appearance change, synthetic poses.

    Place ``k`` (the ``k``-th common file name from ``start``) is put at ``(k * spacing_m, 0)`` on a straight
    route, heading 0, in both traverses, and stamped ``k / rate_hz`` seconds after the traverse's start. The real
    frames are ~240 m of train travel apart and carry no metric pose, so the spacing is a free scale: with the
    default 1 m, a 3576-place route is 3.6 km long. ``tolerance_m = 1.5 * spacing_m``: a match one place away is
    in tolerance and two places away is not, i.e. the usual "±1 frame" of Nordland R@1 (docs/paper.md §2 labels use
    ``<=``, and the half-spacing margin keeps rounding out of it). Wheel odometry for both traverses comes from
    :func:`vprfuse.datasets.synthetic.simulate_wheel_odometry` (1-2 % scale error, heading drift, noise).

    Parameters
    ----------
    n_places : int, optional
        Number of consecutive places (default: all from ``start``).
    spacing_m : float
        Distance between consecutive places, metres (> 0).
    reference, query : str
        Season folder names under ``<root>/nordland`` (``summer`` and ``winter`` in the shared data).
    root : Path, optional
        Folder holding ``nordland/``; default :func:`shared_data_root`.
    start : int
        Index of the first place among the sorted common names.
    rate_hz : float
        Frame rate of the synthetic time stamps.
    seed : int
        Seed of the odometry errors.
    odometry : mapping, optional
        Keyword arguments of :func:`~vprfuse.datasets.synthetic.simulate_wheel_odometry` for both traverses, e.g.
        ``{"scale_error": 0.01, "heading_drift_rad_per_m": np.deg2rad(0.02)}`` for a better-calibrated odometry;
        errors not given are drawn as by default.

    Returns
    -------
    TraversePair
        ``preset="nordland"``, ``condition=f"{reference}-{query}"``; traverses with grey uint8 images
        ``(N, 32, 64)``, odometry and ground truth; ``metadata["places"]`` holds the file names used.

    Raises
    ------
    DataError
        Data absent (the message names the folder expected, see :data:`DATA_ENV`).
    ConfigError
        A bad argument.
    """
    from vprfuse.datasets.synthetic import TraversePair, simulate_wheel_odometry
    from vprfuse.datasets.traverse import Traverse

    if not (isinstance(spacing_m, int | float) and np.isfinite(spacing_m) and spacing_m > 0):
        raise ConfigError(f"argument 'spacing_m': expected a positive distance in metres, got {spacing_m!r}")
    if not (isinstance(rate_hz, int | float) and np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"argument 'rate_hz': expected a positive rate in Hz, got {rate_hz!r}")
    if isinstance(start, bool) or not isinstance(start, int | np.integer) or start < 0:
        raise ConfigError(f"argument 'start': expected a non-negative integer, got {start!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"argument 'seed': expected a non-negative integer, got {seed!r}")
    odo_keys = {"scale_error", "yaw_scale_error", "heading_drift_rad_per_m", "step_noise", "yaw_noise_rad_per_sqrt_m"}
    bad = sorted(set(odometry or {}) - odo_keys)
    if bad:
        raise ConfigError(f"argument 'odometry': unknown field(s) {bad}; expected some of {sorted(odo_keys)}")
    folder = (root or shared_data_root()) / "nordland"
    names = nordland_places(root, reference, query)
    if start >= len(names):
        raise ConfigError(f"argument 'start': {start} is past the last of {len(names)} places in {folder}")
    if n_places is not None:
        if isinstance(n_places, bool) or not isinstance(n_places, int | np.integer) or n_places < 2:
            raise ConfigError(f"argument 'n_places': expected an integer >= 2 or None, got {n_places!r}")
        if start + n_places > len(names):
            raise ConfigError(
                f"argument 'n_places': {n_places} places from start={start} exceed the {len(names)} in {folder}"
            )
        names = names[start : start + int(n_places)]
    else:
        names = names[start:]
    n = len(names)
    gt = np.column_stack([np.arange(n) * float(spacing_m), np.zeros(n), np.zeros(n)])
    times = np.arange(n) / float(rate_hz)
    seed_seq = np.random.SeedSequence(int(seed), spawn_key=(7,))
    ref_rng, qry_rng = (np.random.default_rng(s) for s in seed_seq.spawn(2))
    tolerance_m = 1.5 * float(spacing_m)
    traverses = []
    for k, (season, r) in enumerate(((reference, ref_rng), (query, qry_rng))):
        images = np.stack([_read_grey(folder / season / name) for name in names])
        odom, odom_params = simulate_wheel_odometry(gt, r, **dict(odometry or {}))
        meta = {
            "source": str(folder / season),
            "preset": "nordland",
            "role": ("reference", "query")[k],
            "condition": season,
            "rate_hz": float(rate_hz),
            "spacing_m": float(spacing_m),
            "tolerance_m": tolerance_m,
            "route_length_m": float(gt[-1, 0]),
            "odometry_error": odom_params,
            "image_encoding": "mono8",
            "places": names,
        }
        traverses.append(
            Traverse(
                times_s=_NORDLAND_T0_S + 86_400.0 * k + times,
                odom_xyyaw=odom,
                gt_xyyaw=gt.copy(),
                images=images,
                metadata=meta,
            )
        )
    shapes = {im.shape[1:] for t in traverses if (im := t.images) is not None}
    if len(shapes) != 1:
        raise DataError(f"{folder}: seasons {reference!r} and {query!r} have different image sizes {sorted(shapes)}")
    return TraversePair(
        reference=traverses[0],
        query=traverses[1],
        tolerance_m=tolerance_m,
        preset="nordland",
        condition=f"{reference}-{query}",
    )
