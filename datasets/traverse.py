"""A time-aligned traverse: what one pass of a robot along a route becomes once read from a bag log."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vprfuse.errors import DataError
from vprfuse.fileio import NPZ_ERRORS, atomic_file, npz_problem

if TYPE_CHECKING:
    from vprfuse.datasets.whitening import PCAWhitening

_FORMAT = "vprfuse-traverse/1"
#: Fields a traverse file may leave out (files written before ``odom_covariance`` existed still load).
_OPTIONAL = ("gt_xyyaw", "descriptors", "images", "odom_covariance")


def covariance_problem(cov: np.ndarray) -> tuple[str, np.ndarray] | None:
    """What is wrong with stacked covariances, and where, or None when each is a covariance.

    Parameters
    ----------
    cov : ndarray, shape (N, k, k)

    Returns
    -------
    (str, ndarray of int) or None
        ``("has NaN or infinite values" | "is not symmetric" | "is not positive semi-definite", bad rows)``.
        Symmetry is tested to 1e-6 and the smallest eigenvalue to -1e-9, both relative to the largest entry of
        each matrix, so float rounding in a driver passes.
    """
    c = np.asarray(cov, dtype=np.float64)
    finite = np.isfinite(c).all(axis=(1, 2))
    if not finite.all():
        return "has NaN or infinite values", np.flatnonzero(~finite)
    scale = np.abs(c).max(axis=(1, 2), initial=0.0)
    asym = np.abs(c - np.swapaxes(c, 1, 2)).max(axis=(1, 2), initial=0.0) > 1e-6 * scale
    if asym.any():
        return "is not symmetric", np.flatnonzero(asym)
    low = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2)))[:, 0] < -1e-9 * scale
    if low.any():
        return "is not positive semi-definite", np.flatnonzero(low)
    return None


def path_length_m(xy: np.ndarray) -> np.ndarray:
    """Cumulative planar path length of a polyline.

    Parameters
    ----------
    xy : ndarray, shape (N, 2) or (N, >=2)
        Positions in metres; only the first two columns are used.

    Returns
    -------
    ndarray, shape (N,)
        ``s[0] = 0`` and ``s[i] = s[i-1] + ||xy[i] - xy[i-1]||`` in metres.
    """
    xy = np.asarray(xy, dtype=np.float64)[:, :2]
    if len(xy) == 0:
        return np.zeros(0)
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


@dataclass
class Traverse:
    """One traverse of a route, sampled at image times.

    Parameters
    ----------
    times_s : ndarray, shape (N,)
        Image header stamps in seconds, strictly increasing.
    odom_xyyaw : ndarray, shape (N, 3)
        Wheel-odometry pose (x m, y m, yaw rad) in the odometry frame.
    gt_xyyaw : ndarray, shape (N, 3), optional
        Ground-truth pose (x m, y m, yaw rad) in the map frame.
    descriptors : ndarray, shape (N, d), optional
        Image descriptors (float32, usually L2-normalised).
    images : ndarray, shape (N, H, W) or (N, H, W, 3), optional
        uint8 images (mono or BGR).
    metadata : dict
        JSON-serialisable facts: ``source``, ``topics``, ``descriptor``, ``rate_hz`` and anything else.
    odom_covariance : ndarray, shape (N, 3, 3), optional
        Covariance of the odometry *pose* at each row, as ``nav_msgs/Odometry`` publishes it: the (x, y, yaw)
        rows/columns of its 6x6 ``pose.covariance`` (m², m·rad, rad²), symmetric positive semi-definite. For a
        drifting odometry it grows along the log; the localizers turn it into per-step noise.
    whitening : PCAWhitening, optional
        The whitening the descriptors went through (:mod:`vprfuse.datasets.whitening`); kept so that a query can be
        whitened the same way. Its output length must equal the descriptors'.
    """

    times_s: np.ndarray
    odom_xyyaw: np.ndarray
    gt_xyyaw: np.ndarray | None = None
    descriptors: np.ndarray | None = None
    images: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    odom_covariance: np.ndarray | None = None
    whitening: PCAWhitening | None = None

    def __post_init__(self) -> None:
        self.times_s = np.asarray(self.times_s, dtype=np.float64)
        self.odom_xyyaw = np.asarray(self.odom_xyyaw, dtype=np.float64)
        if self.gt_xyyaw is not None:
            self.gt_xyyaw = np.asarray(self.gt_xyyaw, dtype=np.float64)
        if self.descriptors is not None:
            self.descriptors = np.asarray(self.descriptors)
        if self.images is not None:
            self.images = np.asarray(self.images)
        if self.odom_covariance is not None:
            self.odom_covariance = np.asarray(self.odom_covariance, dtype=np.float64)
        self.validate()

    def __len__(self) -> int:
        return int(self.times_s.shape[0])

    @property
    def source(self) -> str:
        return str(self.metadata.get("source", "<memory>"))

    def validate(self) -> None:
        """Check shapes, finiteness and time order; raise :class:`~vprfuse.errors.DataError` naming the field."""
        src = self.source
        t = self.times_s
        if t.ndim != 1:
            raise DataError(f"{src}: field 'times_s' must have shape (N,), got {t.shape}")
        n = t.shape[0]
        if not np.all(np.isfinite(t)):
            raise DataError(f"{src}: field 'times_s' has non-finite stamps at rows {_bad_rows(t)}")
        if n > 1 and np.any(np.diff(t) <= 0):
            row = int(np.argmax(np.diff(t) <= 0)) + 1
            raise DataError(
                f"{src}: field 'times_s' must be strictly increasing; row {row} has {float(t[row]):.9f} s "
                f"after {float(t[row - 1]):.9f} s (unsorted or duplicate stamps)"
            )
        for name in ("odom_xyyaw", "gt_xyyaw"):
            a = getattr(self, name)
            if a is None:
                continue
            if a.shape != (n, 3):
                raise DataError(f"{src}: field '{name}' must have shape ({n}, 3), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise DataError(f"{src}: field '{name}' has NaN or infinite values at rows {_bad_rows(a)}")
        if self.descriptors is not None:
            d = self.descriptors
            if d.ndim != 2 or d.shape[0] != n:
                raise DataError(f"{src}: field 'descriptors' must have shape ({n}, d), got {d.shape}")
            if not np.all(np.isfinite(d)):
                raise DataError(f"{src}: field 'descriptors' has NaN or infinite values at rows {_bad_rows(d)}")
        if self.whitening is not None:
            if self.descriptors is None or self.whitening.dim != self.descriptors.shape[1]:
                have = None if self.descriptors is None else self.descriptors.shape
                raise DataError(
                    f"{src}: field 'whitening' maps to {self.whitening.dim}-d descriptors, but 'descriptors' is {have}"
                )
        if self.images is not None:
            im = self.images
            if im.ndim not in (3, 4) or im.shape[0] != n or im.dtype != np.uint8:
                raise DataError(
                    f"{src}: field 'images' must be uint8 of shape ({n}, H, W[, 3]), got {im.dtype} {im.shape}"
                )
        if self.odom_covariance is not None:
            c = self.odom_covariance
            if c.shape != (n, 3, 3):
                raise DataError(f"{src}: field 'odom_covariance' must have shape ({n}, 3, 3), got {c.shape}")
            bad = covariance_problem(c)
            if bad is not None:
                raise DataError(f"{src}: field 'odom_covariance' {bad[0]} at rows {_row_list(bad[1])}")

    # ---- derived quantities ----
    @property
    def odometer_m(self) -> np.ndarray:
        """Cumulative wheel-odometry path length, shape (N,), metres (the paper's odometer)."""
        return path_length_m(self.odom_xyyaw)

    @property
    def gt_arclength_m(self) -> np.ndarray:
        """Cumulative ground-truth path length, shape (N,), metres; raises when there is no ground truth."""
        if self.gt_xyyaw is None:
            raise DataError(f"{self.source}: field 'gt_xyyaw' is missing; ground truth is needed here")
        return path_length_m(self.gt_xyyaw)

    @property
    def rate_hz(self) -> float | None:
        r = self.metadata.get("rate_hz")
        return None if r is None else float(r)

    def subset(self, index: np.ndarray | slice) -> Traverse:
        """Rows ``index`` of this traverse as a new traverse (metadata copied)."""

        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[index]

        return Traverse(
            times_s=self.times_s[index],
            odom_xyyaw=self.odom_xyyaw[index],
            gt_xyyaw=take(self.gt_xyyaw),
            descriptors=take(self.descriptors),
            images=take(self.images),
            metadata=dict(self.metadata),
            odom_covariance=take(self.odom_covariance),
            whitening=self.whitening,
        )

    # ---- persistence ----
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the traverse as one ``.npz``, whole or not at all (:func:`vprfuse.fileio.atomic_file`)."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.array(_FORMAT),
            "times_s": self.times_s,
            "odom_xyyaw": self.odom_xyyaw,
            "metadata_json": np.array(json.dumps(self.metadata, sort_keys=True, default=_json_default)),
        }
        for name in _OPTIONAL:
            a = getattr(self, name)
            if a is not None:
                arrays[name] = a
        if self.whitening is not None:
            arrays["whitening_mean"] = self.whitening.mean
            arrays["whitening_projection"] = self.whitening.projection
        with atomic_file(path) as tmp, open(tmp, "wb") as fh:  # a handle: savez would append ".npz" to a name
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]  # numpy's stub takes them for allow_pickle
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Traverse:
        """Read a traverse written by :meth:`save` (``allow_pickle=False``)."""
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: traverse file not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                files = set(z.files)
                missing = [k for k in ("format", "times_s", "odom_xyyaw", "metadata_json") if k not in files]
                if missing:
                    raise DataError(f"{path}: not a vprfuse traverse file; missing field(s) {', '.join(missing)}")
                if str(z["format"]) != _FORMAT:
                    raise DataError(f"{path}: field 'format' is {str(z['format'])!r}, expected {_FORMAT!r}")
                meta = json.loads(str(z["metadata_json"]))
                if not isinstance(meta, dict):
                    raise DataError(f"{path}: field 'metadata_json' must hold a JSON object, got {type(meta).__name__}")
                meta["source"] = str(path)
                opt = {k: (z[k] if k in files else None) for k in _OPTIONAL}
                whitening = None
                if "whitening_mean" in files or "whitening_projection" in files:
                    from vprfuse.datasets.whitening import PCAWhitening

                    if not {"whitening_mean", "whitening_projection"} <= files:
                        raise DataError(f"{path}: fields 'whitening_mean' and 'whitening_projection' come together")
                    whitening = PCAWhitening(z["whitening_mean"], z["whitening_projection"])
                return cls(times_s=z["times_s"], odom_xyyaw=z["odom_xyyaw"], metadata=meta, whitening=whitening, **opt)
        except DataError:
            raise
        except (*NPZ_ERRORS, KeyError) as exc:
            raise DataError(f"{path}: cannot read traverse file ({npz_problem(exc)})") from None


def _bad_rows(a: np.ndarray, limit: int = 5) -> str:
    finite = np.isfinite(a) if a.ndim == 1 else np.isfinite(a).all(axis=tuple(range(1, a.ndim)))
    return _row_list(np.flatnonzero(~finite), limit)


def _row_list(rows: np.ndarray, limit: int = 5) -> str:
    text = ", ".join(str(int(r)) for r in rows[:limit])
    return text + (", ..." if len(rows) > limit else "")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"metadata value of type {type(obj).__name__} is not JSON-serialisable")
