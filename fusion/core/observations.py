"""What the localizer consumes: one query traverse's VPR matches against a reference, and the monitors' verdicts.

Every localizer in :mod:`fusion` (factor graph, Kalman filter, HoQ) reads a :class:`VPRObservations` and returns an
:class:`Estimate`, so policies are compared on exactly the same input.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from vprfuse.datasets.traverse import path_length_m
from vprfuse.errors import VprfuseError
from vprfuse.integrity.matching import MatchCandidates


@dataclass
class VPRObservations:
    """Per-query VPR output against a reference traverse.

    Parameters
    ----------
    times_s : ndarray, shape (N,)
        Query frame stamps, seconds, strictly increasing.
    odom_xyyaw : ndarray, shape (N, 3)
        Query wheel-odometry poses (x m, y m, yaw rad) in the odometry frame.
    match_index : ndarray of int, shape (N,)
        Best-matching reference index per query (argmin of the distance vector).
    match_distance : ndarray, shape (N,)
        Descriptor distance of that best match.
    ref_xyyaw : ndarray, shape (n_ref, 3)
        Reference ground-truth poses in the map frame; a VPR fix for query i sits at ``ref_xyyaw[match_index[i]]``.
    tolerance_m : float
        Localization tolerance, metres (0.5 office, 1.0 campus in the paper).
    probability : ndarray, shape (N,), optional
        The primary monitor's probability that the match is within tolerance.
    verdicts : dict of str to ndarray of bool, shape (N,)
        Accept/reject per gate. Conventional keys: ``"monitor"`` (primary monitor), ``"svm"``, ``"np"``, ``"nr"``,
        ``"oracle"`` (ground-truth labels). ``"vpr"`` (accept everything) is always available.
    gt_xyyaw : ndarray, shape (N, 3), optional
        Query ground truth in the map frame, for metrics and the oracle.
    odom_covariance : ndarray, shape (N, 3, 3), optional
        Per-frame odometry pose covariance, if the bag carried it.
    metadata : dict
        Free-form provenance (reference/query sources, monitor kind, descriptor).
    candidates : MatchCandidates, optional
        The nearest references of every frame with their distances (what the topometric filter reads).
    causal_verdicts : dict of str to ndarray of bool, shape (N,)
        Verdicts a causal run uses in place of ``verdicts`` of the same key: a self-calibrating monitor's verdicts
        from its running fit over the frames seen so far (:mod:`vprfuse.integrity.self_calibration`); ``verdicts``
        then hold the fit over the whole log.
    """

    times_s: np.ndarray
    odom_xyyaw: np.ndarray
    match_index: np.ndarray
    match_distance: np.ndarray
    ref_xyyaw: np.ndarray
    tolerance_m: float
    probability: np.ndarray | None = None
    verdicts: dict[str, np.ndarray] = field(default_factory=dict)
    gt_xyyaw: np.ndarray | None = None
    odom_covariance: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    candidates: MatchCandidates | None = None
    causal_verdicts: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.times_s = np.asarray(self.times_s, dtype=np.float64)
        self.odom_xyyaw = np.asarray(self.odom_xyyaw, dtype=np.float64)
        self.match_index = np.asarray(self.match_index, dtype=np.int64)
        self.match_distance = np.asarray(self.match_distance, dtype=np.float64)
        self.ref_xyyaw = np.asarray(self.ref_xyyaw, dtype=np.float64)
        if self.probability is not None:
            self.probability = np.asarray(self.probability, dtype=np.float64)
        if self.gt_xyyaw is not None:
            self.gt_xyyaw = np.asarray(self.gt_xyyaw, dtype=np.float64)
        self.verdicts = {k: np.asarray(v, dtype=bool) for k, v in self.verdicts.items()}
        self.verdicts.setdefault("vpr", np.ones(len(self.times_s), dtype=bool))
        self.causal_verdicts = {k: np.asarray(v, dtype=bool) for k, v in self.causal_verdicts.items()}
        self.validate()

    def __len__(self) -> int:
        return int(self.times_s.shape[0])

    def validate(self) -> None:
        n = len(self.times_s)
        if n == 0:
            raise VprfuseError("query: the log is empty (no frames); nothing to localize")
        checks: list[tuple[str, np.ndarray | None, tuple[int, ...]]] = [
            ("odom_xyyaw", self.odom_xyyaw, (n, 3)),
            ("match_index", self.match_index, (n,)),
            ("match_distance", self.match_distance, (n,)),
            ("probability", self.probability, (n,)),
            ("gt_xyyaw", self.gt_xyyaw, (n, 3)),
            ("odom_covariance", self.odom_covariance, (n, 3, 3)),
        ]
        checks += [(f"verdicts[{k!r}]", v, (n,)) for k, v in self.verdicts.items()]
        checks += [(f"causal_verdicts[{k!r}]", v, (n,)) for k, v in self.causal_verdicts.items()]
        for name, a, shape in checks:
            if a is None:
                continue
            if a.shape != shape:
                raise VprfuseError(
                    f"observations: field '{name}' has shape {a.shape}, expected {shape} (lengths disagree)"
                )
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                bad = np.flatnonzero(~np.isfinite(a).reshape(n, -1).all(axis=1))[:5]
                raise VprfuseError(f"observations: field '{name}' has NaN or infinite values at rows {bad.tolist()}")
        if self.ref_xyyaw.ndim != 2 or self.ref_xyyaw.shape[1] != 3 or len(self.ref_xyyaw) == 0:
            raise VprfuseError(
                f"reference: ground-truth poses must have shape (n_ref, 3) with n_ref > 0, got {self.ref_xyyaw.shape}"
            )
        if not np.all(np.isfinite(self.ref_xyyaw)):
            raise VprfuseError("reference: ground-truth poses contain NaN or infinite values")
        if np.any(self.match_index < 0) or np.any(self.match_index >= len(self.ref_xyyaw)):
            raise VprfuseError(f"observations: field 'match_index' must lie in [0, {len(self.ref_xyyaw)})")
        if not np.isfinite(self.tolerance_m) or self.tolerance_m <= 0:
            raise VprfuseError(f"observations: tolerance_m must be a positive number of metres, got {self.tolerance_m}")
        if self.candidates is not None:
            self.candidates.validate(n, len(self.ref_xyyaw))

    @property
    def odometer_m(self) -> np.ndarray:
        """Cumulative wheel-odometry path length of the query, shape (N,), metres."""
        return path_length_m(self.odom_xyyaw)

    @property
    def ref_arclength_m(self) -> np.ndarray:
        """Cumulative ground-truth arc length of the reference, shape (n_ref,), metres."""
        return path_length_m(self.ref_xyyaw)

    @property
    def match_xyyaw(self) -> np.ndarray:
        """Pose of the matched reference frame per query, shape (N, 3): where each VPR fix says the robot is."""
        return self.ref_xyyaw[self.match_index]

    def subset(self, index: np.ndarray | slice, odom_xyyaw: np.ndarray | None = None) -> VPRObservations:
        """Frames ``index`` (a slice, a boolean mask of shape (N,) or ascending indices) of this log against the
        same reference, optionally with other odometry (M, 3).

        Odometry poses are cumulative, so keeping every k-th frame keeps the motion between the kept frames exactly:
        this is how a log is thinned to a lower VPR rate.
        """
        if not isinstance(index, slice):
            idx = np.asarray(index)
            index = np.flatnonzero(idx) if idx.dtype == bool else idx.astype(np.int64)
            if index.size == 0 or np.any(np.diff(index) <= 0) or index[0] < 0 or index[-1] >= len(self):
                raise VprfuseError(f"observations: frames to keep must be ascending indices in [0, {len(self)})")

        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[index]

        return VPRObservations(
            times_s=self.times_s[index],
            odom_xyyaw=self.odom_xyyaw[index] if odom_xyyaw is None else odom_xyyaw,
            match_index=self.match_index[index],
            match_distance=self.match_distance[index],
            ref_xyyaw=self.ref_xyyaw,
            tolerance_m=self.tolerance_m,
            probability=take(self.probability),
            verdicts={k: v[index] for k, v in self.verdicts.items()},
            gt_xyyaw=take(self.gt_xyyaw),
            odom_covariance=take(self.odom_covariance),
            metadata=dict(self.metadata),
            candidates=None if self.candidates is None else self.candidates.subset(index),
            causal_verdicts={k: v[index] for k, v in self.causal_verdicts.items()},
        )

    def for_mode(self, mode: str) -> VPRObservations:
        """These observations as a run in ``mode`` reads them: in ``"causal"``, :attr:`causal_verdicts` replace
        the verdicts of their keys (no copy of the arrays; ``self`` where nothing changes)."""
        if mode != "causal" or not self.causal_verdicts:
            return self
        return replace(self, verdicts={**self.verdicts, **self.causal_verdicts}, causal_verdicts={})

    def gate(self, name: str, mode: str | None = None) -> np.ndarray:
        """Accept flags of gate ``name`` (as a run in ``mode`` reads them, :meth:`for_mode`), shape (N,); a clear
        error when that gate was not computed."""
        if name not in self.verdicts:
            raise VprfuseError(f"observations: no verdicts for gate {name!r}; available: {sorted(self.verdicts)}")
        if mode == "causal" and name in self.causal_verdicts:
            return self.causal_verdicts[name]
        return self.verdicts[name]


@dataclass
class Estimate:
    """A localizer's output over one query traverse.

    Parameters
    ----------
    times_s : ndarray, shape (N,)
        Query frame stamps, seconds.
    xyyaw : ndarray, shape (N, 3)
        Estimated pose per frame in the map frame (x m, y m, yaw rad); NaN where not localized.
    localized : ndarray of bool, shape (N,)
        False for frames with no estimate (before the first accepted fix, or HoQ with nothing verified).
    position_sigma_m : ndarray, shape (N,), optional
        Per-frame 1-sigma position uncertainty, metres (sqrt of the mean of the x and y variances).
    ref_index : ndarray of int, shape (N,), optional
        Estimated reference index per frame (HoQ-style localizers), -1 where not localized.
    policy, mode : str
        How it was made, e.g. ``"gated"``, ``"smooth"``.
    info : dict
        Diagnostics: timings (s), number of fixes used, optimiser iterations, ...
    """

    times_s: np.ndarray
    xyyaw: np.ndarray
    localized: np.ndarray
    position_sigma_m: np.ndarray | None = None
    ref_index: np.ndarray | None = None
    policy: str = ""
    mode: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.times_s.shape[0])
