"""Loaders for the real public data kept in ``../shared/data`` (never shipped with the project)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets.errors import InputError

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
        raise InputError(f"{path}: {what} not found; set {DATA_ENV} to the folder holding the shared data")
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
        raise InputError(f"{path}: fields 'similarity' {sim.shape} and 'correct' {correct.shape} must match")
    lo, hi = float(np.min(sim)), float(np.max(sim))
    dist = (hi - sim) / (hi - lo) if hi > lo else np.zeros_like(sim)
    return SpedTestScores(technique=technique, distances=dist, correct=correct)
