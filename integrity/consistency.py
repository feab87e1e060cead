"""Odometry consistency of consecutive VPR matches: the features of the ``"odo"`` and ``"48+odo"`` layouts.

Not in the paper (whose monitor sees one query at a time); a vprfuse addition. Two correct matches, of the current
query ``i`` and of an earlier query ``j``, must sit relative to each other as the query's wheel odometry says the
robot moved. For each look-back ``L`` (in tolerances of travelled distance) the earlier query ``j`` is the last one at
least ``L * tolerance`` of odometry path behind ``i``; the odometry step ``j -> i``, expressed in the robot's frame at
``j``, is applied at the matched reference pose of ``j`` and compared with the matched reference position of ``i``:

    residual_L = || ref_xy[m_i] - (ref_xy[m_j] + R(ref_yaw[m_j]) R(-odom_yaw_j) (odom_xy_i - odom_xy_j)) ||

Feature ``L`` is ``log(1 + min(residual_L / tolerance, 50))``; where no query lies that far back (the start of a
traverse) it is the cap ``log(51)``: an unconfirmed match looks inconsistent, which is the cautious side.

Only earlier queries are used, so the features are causal (the same in smoothing and causal localization). Being
measured in tolerances, they keep their meaning across worlds of different scale. Inputs are what localization has
anyway: the matched reference poses (the VPR fixes) and the query's odometry; no query ground truth.
"""

from __future__ import annotations

import numpy as np

from vprfuse.errors import DataError

__all__ = [
    "CONSISTENCY_LAGS",
    "SEQUENCE_LAYOUTS",
    "add_sequence_layouts",
    "descriptor_layouts",
    "odometry_consistency",
]

#: Look-backs, in tolerances of odometry path length.
CONSISTENCY_LAGS: tuple[float, ...] = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
#: Residuals beyond this many tolerances are clipped (a wrong match is wrong, however far).
_CAP = 50.0
#: Layouts that need odometry and reference poses besides the descriptors, with the descriptor layout they extend.
SEQUENCE_LAYOUTS: dict[str, str | None] = {"odo": None, "48+odo": "48"}


def odometry_consistency(
    match_index: np.ndarray,
    ref_xyyaw: np.ndarray,
    odom_xyyaw: np.ndarray,
    tolerance_m: float,
    lags: tuple[float, ...] = CONSISTENCY_LAGS,
) -> np.ndarray:
    """The consistency features of every query (see the module docstring).

    Parameters
    ----------
    match_index : ndarray of int, shape (N,)
        Best-match reference of each query.
    ref_xyyaw : ndarray, shape (Nr, 3)
        Reference poses (x, y in m; yaw in rad).
    odom_xyyaw : ndarray, shape (N, 3)
        The query's wheel odometry, in its own frame.
    tolerance_m : float
        Localization tolerance (m): the unit of the look-backs and the residuals.
    lags : tuple of float
        Look-backs in tolerances.

    Returns
    -------
    ndarray, shape (N, len(lags)), float64
    """
    idx = np.asarray(match_index, dtype=np.int64)
    ref = np.asarray(ref_xyyaw, dtype=np.float64)
    odom = np.asarray(odom_xyyaw, dtype=np.float64)
    n = idx.shape[0]
    if odom.shape != (n, 3):
        raise DataError(f"odometry: shape {odom.shape}; expected ({n}, 3), one x, y, yaw per query")
    if ref.ndim != 2 or ref.shape[1] != 3:
        raise DataError(f"reference poses: shape {ref.shape}; expected (Nr, 3) x, y, yaw")
    tol = float(tolerance_m)
    if not (np.isfinite(tol) and tol > 0):
        raise DataError(f"tolerance_m: {tolerance_m!r}; expected a positive distance (m)")
    if n == 0:
        return np.zeros((0, len(lags)))
    r = ref[idx]
    path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(odom[:, :2], axis=0).T))])
    out = np.empty((n, len(lags)))
    for c, lag in enumerate(lags):
        j = np.searchsorted(path, path - lag * tol, side="right") - 1  # last query at least lag*tol behind
        has = j >= 0
        j = np.where(has, j, 0)
        d = odom[:, :2] - odom[j, :2]
        body = _rotate(d, -odom[j, 2])  # odometry step j -> i in the robot's frame at j
        pred = r[j, :2] + _rotate(body, r[j, 2])
        res = np.hypot(*(r[:, :2] - pred).T) / tol
        out[:, c] = np.log1p(np.where(has, np.minimum(res, _CAP), _CAP))
    return out


def _rotate(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)


def descriptor_layouts(layouts: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The layouts :func:`~vprfuse.integrity.matching.match` must compute so that ``layouts`` can be completed."""
    out: list[str] = []
    for name in layouts:
        base = SEQUENCE_LAYOUTS[name] if name in SEQUENCE_LAYOUTS else name
        if base is not None and base not in out:
            out.append(base)
    return tuple(out)


def add_sequence_layouts(
    features: dict[str, np.ndarray],
    layouts: tuple[str, ...] | list[str],
    match_index: np.ndarray,
    ref_xyyaw: np.ndarray | None,
    odom_xyyaw: np.ndarray,
    tolerance_m: float,
) -> dict[str, np.ndarray]:
    """Add the sequence layouts among ``layouts`` to ``features`` (in place; also returned).

    ``features`` must hold the descriptor layouts they extend (:func:`descriptor_layouts`); ``ref_xyyaw`` (the
    reference's poses, shape (M, 3)) may be None only where no sequence layout is wanted.
    """
    wanted = [name for name in layouts if name in SEQUENCE_LAYOUTS]
    if not wanted:
        return features
    if ref_xyyaw is None:
        raise DataError(f"layouts {wanted} need the reference traverse's poses (field 'gt_xyyaw')")
    odo = odometry_consistency(match_index, ref_xyyaw, odom_xyyaw, tolerance_m)
    for name in wanted:
        base = SEQUENCE_LAYOUTS[name]
        features[name] = odo if base is None else np.hstack([features[base], odo])
    return features
