"""The one monitor interface: fit on features of one layout, say how likely a VPR match is in tolerance, save/load.

Every integrity monitor (the MLP of the paper, the SVM of Carson et al. 2022, the naive distance thresholds) is a
:class:`Monitor`. A monitor reads the feature matrix of its own layout, ``X = vpr_matches.features[monitor.layout]``
(layouts and widths in :data:`vprfuse.integrity.features.LAYOUTS`), and returns ``P(in tolerance)`` per row.

Files: one ``.npz`` per monitor, read with ``np.load(allow_pickle=False)`` only. It holds the string fields
``kind``, ``layout`` and ``metadata`` (a JSON object: format, kind, layout, threshold, hyperparameters, library
versions, ``training_context``, ``training_report`` and whatever else the subclass records) plus the subclass's
numeric arrays under ``a__<name>``. Files are written through :func:`vprfuse.fileio.atomic_file`, so an interrupted
save leaves nothing half-written. A file that cannot be read as a monitor raises
:class:`~vprfuse.errors.MonitorFileError`.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
from abc import ABC, abstractmethod
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np

from vprfuse.errors import ConfigError, DataError, MonitorFileError, VprfuseError
from vprfuse.fileio import NPZ_ERRORS, atomic_file, npz_problem
from vprfuse.integrity.features import LAYOUTS

#: Value of the ``format`` metadata field of every monitor file.
FILE_FORMAT = "vprfuse-monitor"
#: Version of the file layout; bumped when a reader could no longer understand older files.
FORMAT_VERSION = 1
#: Monitor kind -> (module, class) implementing it; imported lazily so that this module stays the base.
KINDS: dict[str, tuple[str, str]] = {
    "mlp": ("vprfuse.integrity.mlp", "MLPMonitor"),
    "svm": ("vprfuse.integrity.svm", "SVMMonitor"),
    "threshold": ("vprfuse.integrity.thresholds", "ThresholdMonitor"),
}
_ARRAY_PREFIX = "a__"


def library_versions() -> dict[str, str]:
    """Versions of the libraries a saved monitor depends on (recorded in every file, for provenance)."""
    import sklearn
    import torch

    versions = {"python": platform.python_version(), "numpy": np.__version__, "scikit-learn": sklearn.__version__}
    versions["torch"] = torch.__version__
    try:
        from importlib.metadata import version

        versions["vprfuse"] = version("vprfuse")
    except Exception:  # not installed as a distribution (running from a checkout)
        versions["vprfuse"] = "unknown"
    return versions


def check_layout(layout: str, name: str = "layout") -> str:
    """Return ``layout`` if it is a key of :data:`~vprfuse.integrity.features.LAYOUTS`, else raise an error."""
    if not isinstance(layout, str) or layout not in LAYOUTS:
        raise ConfigError(f"{name}: unknown feature layout {layout!r}, expected one of {sorted(LAYOUTS)}")
    return layout


def check_labels(y: Any, n_rows: int, name: str = "y") -> np.ndarray:
    """Validate binary labels (1 = best match in tolerance) and return them as int64, shape (n_rows,).

    Raises
    ------
    DataError
        If ``y`` is not 1-D of length ``n_rows`` or holds anything other than 0/1 (``bool`` is accepted).
    """
    try:
        arr = np.asarray(y)
    except Exception as exc:
        raise DataError(f"{name}: labels must be an array of 0/1 values ({exc})") from None
    if arr.ndim != 1:
        raise DataError(f"{name}: labels must be 1-D with one value per row, got shape {arr.shape}")
    if arr.shape[0] != n_rows:
        raise DataError(f"{name}: expected {n_rows} labels (one per row of X), got {arr.shape[0]}")
    if arr.dtype == bool:
        return arr.astype(np.int64)
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise DataError(f"{name}: labels must be 0 or 1, got dtype {arr.dtype}")
    bad = np.flatnonzero((arr != 0) & (arr != 1))
    if bad.size:
        first = arr[bad[0]].item()
        raise DataError(f"{name}: labels must be 0 or 1, got {first!r} at row {bad[0]} ({bad.size} bad rows)")
    return arr.astype(np.int64)


def check_features(X: Any, layout: str, name: str = "X") -> np.ndarray:
    """Validate a feature matrix of ``layout`` and return it as float64, shape (N, LAYOUTS[layout]).

    A 1-D array is accepted only for one-column layouts (``"distance"``) and read as one column.

    Raises
    ------
    DataError
        On a wrong width (naming the expected layout and width), a non-numeric array, or a non-finite row.
    """
    width = LAYOUTS[layout]
    try:
        arr = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name}: features must be a numeric array ({exc})") from None
    if arr.ndim == 1 and width == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DataError(
            f"{name}: monitor expects layout {layout!r} ({width} features) as a 2-D array (rows x features), "
            f"got shape {arr.shape}"
        )
    if arr.shape[1] != width:
        raise DataError(f"{name}: monitor expects layout {layout!r} ({width} features), got {arr.shape[1]} columns")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        more = f" ({bad.size} rows in all)" if bad.size > 1 else ""
        raise DataError(f"{name}: row {bad[0]} holds a NaN or infinite feature{more}; features must be finite")
    return arr


def _monitor_class(kind: str, path: Path) -> type[Monitor]:
    if kind not in KINDS:
        raise MonitorFileError(f"{path}: field 'kind' is {kind!r}, expected one of {sorted(KINDS)}")
    module, name = KINDS[kind]
    return getattr(importlib.import_module(module), name)


def _read_file(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a monitor file: (metadata dict, arrays by name). Anything that is not one raises MonitorFileError."""
    path = Path(path)
    if not path.is_file():
        raise MonitorFileError(f"{path}: monitor file not found")
    not_monitor = f"{path}: not a vprfuse monitor file"
    try:
        z = np.load(path, allow_pickle=False)
    except NPZ_ERRORS as exc:
        raise MonitorFileError(f"{not_monitor} (expected an .npz archive; {npz_problem(exc)})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise MonitorFileError(f"{not_monitor} (a single .npy array, expected an .npz archive)")
    try:
        with z:
            if "metadata" not in z.files:
                raise MonitorFileError(f"{not_monitor} (field 'metadata' missing)")
            meta = json.loads(str(z["metadata"][()]))
            arrays = {k[len(_ARRAY_PREFIX) :]: z[k] for k in z.files if k.startswith(_ARRAY_PREFIX)}
    except MonitorFileError:
        raise
    except (*NPZ_ERRORS, KeyError, TypeError) as exc:
        raise MonitorFileError(f"{path}: monitor file is truncated or corrupt ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FILE_FORMAT:
        raise MonitorFileError(f"{not_monitor} (field 'metadata.format' is not {FILE_FORMAT!r})")
    if int(meta.get("format_version", -1)) > FORMAT_VERSION:
        raise MonitorFileError(
            f"{path}: field 'format_version' is {meta.get('format_version')}, this vprfuse reads up to "
            f"{FORMAT_VERSION}; upgrade vprfuse"
        )
    for field in ("kind", "layout"):
        if not isinstance(meta.get(field), str):
            raise MonitorFileError(f"{path}: field 'metadata.{field}' missing or not a string")
    if meta["kind"] != "threshold":  # a threshold may be +inf (accept all); learned weights are always finite
        for name, a in arrays.items():
            if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
                raise MonitorFileError(f"{path}: field {name!r} has NaN or infinite values; the file is damaged")
    return meta, arrays


class Monitor(ABC):
    """Integrity monitor: ``P(best VPR match in tolerance)`` from the features of one layout.

    Subclasses set the class attribute :attr:`kind` and the instance attributes :attr:`layout` and
    :attr:`threshold`, and implement :meth:`fit`, :meth:`predict_proba`, :meth:`_state` and :meth:`_from_state`.

    Attributes
    ----------
    kind : str
        ``"mlp"``, ``"svm"`` or ``"threshold"`` (the key stored in files; see :data:`KINDS`).
    layout : str
        Feature layout read from ``VPRMatches.features`` (a key of :data:`~vprfuse.integrity.features.LAYOUTS`).
    threshold : float
        Decision threshold on :meth:`predict_proba`: a match is accepted where ``P >= threshold``.
    """

    kind: ClassVar[str]
    layout: str
    threshold: float
    #: What the monitor was trained on (descriptor name and dimension, layout, tolerances, sources, environments);
    #: saved with it, so a user cannot silently apply a monitor to features of another descriptor.
    training_context: dict[str, Any]
    #: How it was trained: model-selection candidates and scores, the choice, calibration (see
    #: :class:`vprfuse.integrity.training.TrainingReport`); saved with it.
    training_report: dict[str, Any]

    @property
    def n_features(self) -> int:
        """Width of the feature rows this monitor reads (``LAYOUTS[self.layout]``)."""
        return LAYOUTS[self.layout]

    @property
    def is_fitted(self) -> bool:
        """Whether the monitor has been fitted (or loaded) and can predict."""
        return self._is_fitted()

    # --- the estimator interface -------------------------------------------------------------------------------
    @abstractmethod
    def fit(self, X: np.ndarray, y: np.ndarray) -> Self:
        """Fit on features ``X`` (N, n_features) of :attr:`layout` and labels ``y`` (N,), 1 = in tolerance."""

    @abstractmethod
    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Probability that each row's best match is in tolerance, shape (N,), float64 in [0, 1]."""

    def predict(self, X: np.ndarray, threshold: float | None = None) -> np.ndarray:
        """Accept (True) or reject each row's best match, shape (N,), bool.

        Parameters
        ----------
        X : ndarray, shape (N, n_features)
        threshold : float, optional
            Accept where ``predict_proba(X) >= threshold``; default :attr:`threshold`.
        """
        t = self.threshold if threshold is None else check_probability_threshold(threshold)
        return self.predict_proba(X) >= t

    def log_thresholds(self, scores: np.ndarray, causal: bool = False) -> np.ndarray:
        """The threshold each frame of one log is judged by, from the log's :meth:`predict_proba` ``scores`` (shape
        (N,), frame order), shape (N,): :attr:`threshold` everywhere, unless the monitor self-calibrates
        (:mod:`vprfuse.integrity.self_calibration`): then the log's own fit, over the whole log or, ``causal``,
        over the frames before each one."""
        return np.full(np.asarray(scores).shape[0], float(self.threshold))

    def accept_log(self, X: np.ndarray, causal: bool = False) -> np.ndarray:
        """Verdicts on one log's rows in frame order, shape (N,), bool: :meth:`predict` unless the monitor
        self-calibrates (see :meth:`log_thresholds`)."""
        return self.predict(X)

    def accept(
        self,
        features: Mapping[str, np.ndarray],
        match_distance: np.ndarray,
        comparison: str = "monitor",
        causal: bool = False,
    ) -> np.ndarray:
        """This monitor's verdict on each query of one log (rows in frame order), shape (N,) bool: by default
        :meth:`accept_log` on ``features[self.layout]`` (so an SVM decides by its decision function, not its
        probability, and a self-calibrating MLP by a threshold fitted on this log).

        Parameters
        ----------
        features : dict of str to ndarray
            The set's features per layout (``VPRMatches.features``), each shape (N, n_features).
        match_distance : ndarray, shape (N,)
            Best-match distances, for a monitor whose rule compares them.
        comparison : {"strict", "inclusive", "monitor"}
            How a distance-threshold monitor compares (:meth:`ThresholdMonitor.accept`); other monitors use their
            own rule whatever it says.
        causal : bool
            A self-calibrating monitor's verdicts from its running fit (the frames before each one) instead of its
            fit over the whole log.
        """
        return np.asarray(self.accept_log(self.features_of(features), causal=causal), dtype=bool)

    def features_of(self, features: Mapping[str, np.ndarray]) -> np.ndarray:
        """``features[self.layout]``; :class:`~vprfuse.errors.DataError` where that layout was not computed."""
        if self.layout not in features:
            raise DataError(f"features of layout {self.layout!r} were not computed for this set")
        return features[self.layout]

    # --- persistence ---------------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the fitted monitor to one ``.npz`` file (atomically: temporary name, then rename).

        Returns
        -------
        Path
            The written path (exactly ``path``; no suffix is added).
        """
        self._require_fitted()
        path = Path(path)
        if not path.parent.is_dir():
            raise ConfigError(f"{path}: folder {path.parent} does not exist")
        extra, arrays = self._state()
        meta = {
            "format": FILE_FORMAT,
            "format_version": FORMAT_VERSION,
            "kind": self.kind,
            "layout": self.layout,
            "threshold": float(self.threshold),
            "versions": library_versions(),
            "training_context": dict(getattr(self, "training_context", {}) or {}),
            "training_report": dict(getattr(self, "training_report", {}) or {}),
            **extra,
        }
        payload: dict[str, np.ndarray] = {
            "kind": np.array(self.kind),
            "layout": np.array(self.layout),
            "metadata": np.array(json.dumps(meta)),
        }
        for name, arr in arrays.items():
            payload[_ARRAY_PREFIX + name] = np.asarray(arr)
        with atomic_file(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **payload)  # type: ignore[arg-type]  # numpy's stub takes the arrays for allow_pickle; atomic_file fsyncs the finished file before the rename
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Monitor:
        """Read a monitor written by :meth:`save`.

        Called on :class:`Monitor` itself it returns whichever subclass the file's ``kind`` names (as
        :func:`load_monitor`); called on a subclass it also checks that the file holds that kind.
        """
        meta, arrays = _read_file(path)
        target = _monitor_class(meta["kind"], Path(path))
        if cls is not Monitor and not issubclass(target, cls):
            raise MonitorFileError(f"{path}: field 'kind' is {meta['kind']!r}, expected {cls.kind!r}")
        if meta["layout"] not in LAYOUTS:
            raise MonitorFileError(f"{path}: field 'layout' is {meta['layout']!r}, expected one of {sorted(LAYOUTS)}")
        try:
            monitor = target._from_state(meta, arrays)
            monitor.training_context = dict(meta.get("training_context") or {})
            monitor.training_report = dict(meta.get("training_report") or {})
        except MonitorFileError:
            raise
        except VprfuseError as exc:  # a parameter stored in the file that the constructor refuses
            raise MonitorFileError(f"{path}: monitor file holds an invalid setting ({exc})") from None
        except (KeyError, ValueError, TypeError, IndexError, RuntimeError) as exc:
            raise MonitorFileError(
                f"{path}: monitor file is incomplete or corrupt ({type(exc).__name__}: {exc})"
            ) from None
        return monitor

    @abstractmethod
    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """What to save: (JSON-serialisable metadata, numeric arrays by name)."""

    @classmethod
    @abstractmethod
    def _from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """Rebuild a fitted monitor from what :meth:`_state` returned."""

    @abstractmethod
    def _is_fitted(self) -> bool: ...

    # --- helpers for subclasses ----------------------------------------------------------------------------------
    def _require_fitted(self) -> None:
        if not self._is_fitted():
            raise ValueError(f"{type(self).__name__}: monitor is not fitted; call fit(X, y) or load a saved one")

    def _check_X(self, X: Any, name: str = "X") -> np.ndarray:
        return check_features(X, self.layout, name)

    def _check_Xy(self, X: Any, y: Any, min_rows: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Validated features and labels to fit on: at least ``min_rows`` rows and both classes."""
        X = self._check_X(X)
        if X.shape[0] == 0:
            raise DataError("X: no rows to fit on")
        y = check_labels(y, X.shape[0])
        n_in = int(y.sum())
        if X.shape[0] < min_rows or n_in in (0, y.size):
            raise DataError(
                f"{type(self).__name__}: {y.size} training rows, {n_in} in tolerance and {y.size - n_in} out; "
                f"fitting needs at least {min_rows} rows and samples of each class"
            )
        return X, y

    def __repr__(self) -> str:
        state = "fitted" if self._is_fitted() else "not fitted"
        return f"{type(self).__name__}(layout={self.layout!r}, threshold={self.threshold!r}, {state})"


def check_probability_threshold(threshold: Any, name: str = "threshold") -> float:
    """Return ``threshold`` as a float in [0, 1], else raise :class:`ConfigError`."""
    try:
        t = float(threshold)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a probability in [0, 1], got {threshold!r}") from None
    if not 0.0 <= t <= 1.0:
        raise ConfigError(f"{name}: expected a probability in [0, 1], got {t}")
    return t


def load_monitor(path: str | os.PathLike) -> Monitor:
    """Load any saved monitor; returns the subclass named by the file's ``kind`` field.

    Raises
    ------
    MonitorFileError
        If the file is missing, is not a monitor file, is truncated, or names an unknown kind.
    """
    return Monitor.load(path)


def fit_standard_scaler(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and scale of scikit-learn's ``StandardScaler`` (ddof 0; near-constant columns get scale 1).

    Returns
    -------
    mean, scale : ndarray, shape (n_features,), float64
        Apply as ``(X - mean) / scale``; kept as plain arrays so files need no pickled scikit-learn object.
    """
    from sklearn.preprocessing import StandardScaler

    sc = StandardScaler().fit(X)
    return np.asarray(sc.mean_, dtype=np.float64).copy(), np.asarray(sc.scale_, dtype=np.float64).copy()
