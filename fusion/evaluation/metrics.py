"""Localization metrics: along-/cross-track error to the reference route, unaligned APE, the paper's Experiment-2
precision and recall, and the precision and recalls of the accepted VPR fixes (counts and ratios from
:mod:`vprfuse.integrity.precision_recall`).

Conventions (docs/paper.md §2, §6.8, §8; ``docs/libraries.md`` §4):

* Along-track positions are arc lengths of the reference ground-truth path. One definition,
  :func:`track_errors`, scores every estimate: the ground truth is projected onto the nearest point of the route,
  and the estimate onto the pass of the route (a run of segments within :data:`PASS_RADIUS_M` of its nearest
  point) that lies nearest that arc position, so that on a route that revisits a place an estimate at the right
  place is not charged a lap. On a closed route (its last vertex within :func:`route_period_m`'s gap of its
  first) arc differences wrap around the loop (:func:`arc_difference_m`), so the seam costs nothing. On an open
  route that visits each place once both rules change nothing.
* A HoQ-style estimate (with ``ref_index``) is scored as the authors' code does, ``|s_ref[true] − s_ref[est]|`` with
  ``true`` the reference frame nearest the query's ground truth (wrapped on a closed route as above); any other
  estimate by projecting both the estimate and the ground truth onto the reference polyline.
* Single-query labels use ``error <= tolerance`` (docs/paper.md §2); Experiment-2 ground truth uses strict ``<``
  (the code's own small inconsistency, kept).
* Every statistic is over the *evaluated* frames: the HoQ decision frames, i.e. from
  :func:`~vprfuse.fusion.core.hoq.first_decision_index`
  on (the first ≈``start_m`` of odometry is skipped, as in the paper).

One module, over 500 lines, because it holds the one definition of every metric, so that every output and
benchmark scores alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.hoq import first_decision_index, hoq_windows
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.se2 import between
from vprfuse.integrity.precision_recall import confusion

__all__ = [
    "FrameEvaluation",
    "PathProjection",
    "PASS_RADIUS_M",
    "WITHIN_3_SIGMA_EXPECTED",
    "along_track_error_index_m",
    "arc_difference_m",
    "along_track_error_m",
    "along_track_from_arclength_m",
    "ape_statistics",
    "evaluate",
    "evaluate_frames",
    "history_possible",
    "nearest_index",
    "project_to_path",
    "route_period_m",
    "rpe_per_distance",
    "summarize",
    "track_errors",
    "unscorable_reason",
]

EVALUATE_KEYS = (
    "along_track_mean_m",
    "along_track_median_m",
    "along_track_max_m",
    "cross_track_mean_m",
    "ape_rmse_m",
    "ape_mean_m",
    "ape_median_m",
    "ape_max_m",
    "precision",
    "recall",
    "strict_precision",
    "localized_fraction",
    "fix_precision",
    "fix_recall",
    "fix_query_recall",
    "position_sigma_median_m",
    "within_3_sigma",
    "n_frames",
)

#: Share of 2-D errors within 3 sigma when the sigma is right (isotropic Gaussian, per-axis sigma): 1 - exp(-9/2).
WITHIN_3_SIGMA_EXPECTED = 1.0 - float(np.exp(-4.5))
#: Another pass of the route within this distance (m) of a point's nearest pass is also "at" the point
#: (:func:`project_to_path` with ``near_arclength_m``): two passes of one corridor lie closer than this.
PASS_RADIUS_M = 2.0
#: A route whose last vertex lies within this distance (m), or within five median steps, of its first is closed.
CLOSED_GAP_M = 1.0


# ---------------------------------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------------------------------
def _xy(name: str, a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] < 2:
        raise VprfuseError(
            f"metrics: argument '{name}' must have shape (N, 2) or (N, 3) (x m, y m[, yaw]), got {a.shape}"
        )
    return a[:, :2]


def nearest_index(points_xy: np.ndarray, ref_xy: np.ndarray) -> np.ndarray:
    """Index of the nearest reference position (Euclidean, first index on ties) for every point.

    Parameters
    ----------
    points_xy : ndarray, shape (N, 2) or (N, 3)
        Positions, metres (only x, y are used).
    ref_xy : ndarray, shape (n_ref, 2) or (n_ref, 3)
        Reference positions, metres.

    Returns
    -------
    ndarray of int64, shape (N,)
        What ``argmin_j ||ref_xy[j] − p||²`` gives for each point (a k-d tree for the candidates, then the exact
        squared distances with ties to the first index, as :func:`vprfuse.integrity.matching.ground_truth`), without an
        (N, n_ref) matrix.
    """
    p = _xy("points_xy", points_xy)
    r = _xy("ref_xy", ref_xy)
    if r.shape[0] == 0:
        raise VprfuseError("metrics: argument 'ref_xy' is empty; the reference needs at least one frame")
    if p.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    tree = cKDTree(r)
    dist, _ = tree.query(p, k=1)
    # every reference within a hair of the nearest distance, then the exact first-index argmin among them
    groups = tree.query_ball_point(p, dist * (1 + 1e-9) + 1e-12)
    counts = np.fromiter((len(g) for g in groups), dtype=np.int64, count=len(groups))
    cand = np.fromiter((i for g in groups for i in g), dtype=np.int64, count=int(counts.sum()))
    owner = np.repeat(np.arange(p.shape[0]), counts)
    dx, dy = p[owner, 0] - r[cand, 0], p[owner, 1] - r[cand, 1]
    d2 = dx * dx + dy * dy  # the squared distance vprfuse.integrity.matching.ground_truth minimises: same tie-breaking
    order = np.lexsort((cand, d2, owner))
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return cand[order][first]


@dataclass
class PathProjection:
    """Points projected onto a polyline.

    Attributes
    ----------
    arclength_m : ndarray, shape (N,)
        Arc length of the foot point along the polyline, metres from its first vertex.
    cross_track_m : ndarray, shape (N,)
        Signed perpendicular offset, metres: positive to the left of the direction of travel.
    segment : ndarray of int64, shape (N,)
        Segment ``k`` (vertices k, k+1) holding the foot point.
    """

    arclength_m: np.ndarray
    cross_track_m: np.ndarray
    segment: np.ndarray


def route_period_m(path_xy: np.ndarray) -> float | None:
    """The loop length (m) of a closed route, or None for an open one.

    A route is closed where its last vertex lies within ``max(CLOSED_GAP_M, 5 median steps)`` of its first and the
    route is at least ten times that long; the loop length then includes the closing gap.
    """
    v = _xy("path_xy", path_xy)
    if v.shape[0] < 3:
        return None
    steps = np.hypot(*np.diff(v, axis=0).T)
    length = float(steps.sum())
    gap = float(np.hypot(*(v[-1] - v[0])))
    limit = max(CLOSED_GAP_M, 5.0 * float(np.median(steps)))
    return length + gap if gap <= limit and length >= 10.0 * limit else None


def arc_difference_m(s_a: np.ndarray, s_b: np.ndarray, period_m: float | None = None) -> np.ndarray:
    """``|s_a − s_b|`` (m), the shorter way round a closed route of loop length ``period_m`` (None: open)."""
    d = np.abs(np.asarray(s_a, dtype=np.float64) - np.asarray(s_b, dtype=np.float64))
    if period_m is None:
        return d
    d = np.mod(d, period_m)
    return np.minimum(d, period_m - d)


def project_to_path(
    points_xy: np.ndarray,
    path_xy: np.ndarray,
    near_arclength_m: np.ndarray | None = None,
    pass_radius_m: float = PASS_RADIUS_M,
    period_m: float | None = None,
) -> PathProjection:
    """Project points onto a polyline (the reference route): onto its nearest point, or onto the pass nearest an arc.

    Without ``near_arclength_m`` the nearest segment over the whole route is used (first segment on equal
    distances), so on a route that passes the same place twice a point may project to either pass. With it, every
    pass within ``pass_radius_m`` of the nearest distance is a candidate (a pass: a run of consecutive segments that
    close, each represented by its nearest segment) and the one whose foot lies nearest ``near_arclength_m[i]``
    along the route (:func:`arc_difference_m` with ``period_m``) is used; on a route that visits the point's
    neighbourhood once that is the nearest segment again.

    Parameters
    ----------
    points_xy : ndarray, shape (N, 2) or (N, 3)
        Positions, metres.
    path_xy : ndarray, shape (n, 2) or (n, 3)
        Route vertices in travel order, metres.
    near_arclength_m : ndarray, shape (N,), optional
        Arc length (m) each point's pass should lie nearest (the ground truth's, when projecting an estimate).
    pass_radius_m : float
        Metres beyond the nearest distance within which another pass is a candidate.
    period_m : float, optional
        Loop length of a closed route (:func:`route_period_m`); None: open.

    Returns
    -------
    PathProjection
        Arc length (m), signed cross-track offset (m, left positive) and segment index per point.
    """
    p = _xy("points_xy", points_xy)
    v = _xy("path_xy", path_xy)
    n = v.shape[0]
    if n == 0:
        raise VprfuseError("metrics: argument 'path_xy' is empty; the route needs at least one vertex")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise VprfuseError(
            "metrics: arguments 'points_xy' and 'path_xy' must be finite (project localized frames only)"
        )
    m = p.shape[0]
    s_vert = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(v, axis=0).T))])
    if n == 1 or m == 0:
        r = np.hypot(p[:, 0] - v[0, 0], p[:, 1] - v[0, 1]) if n == 1 else np.zeros(0)
        return PathProjection(np.zeros(m), r, np.zeros(m, dtype=np.int64))
    a, b = v[:-1], v[1:]
    seg = b - a
    seg_len2 = np.einsum("ij,ij->i", seg, seg)
    max_half = 0.5 * float(np.sqrt(seg_len2.max()))
    # The foot point on segment (a, b) lies within half its length of a vertex, so a segment closer than the nearest
    # vertex must have a vertex within (nearest-vertex distance + half the longest segment): only those are tried.
    near = None if near_arclength_m is None else np.asarray(near_arclength_m, dtype=np.float64)
    if near is not None and near.shape != (m,):
        raise VprfuseError(f"metrics: argument 'near_arclength_m' must have shape ({m},), got {near.shape}")
    reach = 0.0 if near is None else float(pass_radius_m)
    tree = cKDTree(v)
    d_vert, _ = tree.query(p, k=1)
    groups = tree.query_ball_point(p, d_vert + max_half + reach + 1e-9)
    counts = np.fromiter((len(g) for g in groups), dtype=np.int64, count=m)
    verts = np.fromiter((i for g in groups for i in g), dtype=np.int64, count=int(counts.sum()))
    owner = np.repeat(np.arange(m), counts)
    segs = np.concatenate([np.clip(verts - 1, 0, n - 2), np.clip(verts, 0, n - 2)])
    owner = np.concatenate([owner, owner])
    pair = np.unique(owner * (n - 1) + segs)  # de-duplicate (point, segment) pairs, sorted by point then segment
    owner, segs = pair // (n - 1), pair % (n - 1)
    rel = p[owner] - a[segs]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(seg_len2[segs] > 0, np.einsum("ij,ij->i", rel, seg[segs]) / seg_len2[segs], 0.0)
    t = np.clip(t, 0.0, 1.0)
    foot = a[segs] + t[:, None] * seg[segs]
    dist = np.hypot(p[owner, 0] - foot[:, 0], p[owner, 1] - foot[:, 1])
    order = np.lexsort((segs, dist, owner))
    first = np.searchsorted(owner[order], np.arange(m), side="left")
    k = order[first]
    if near is not None:
        k = _nearest_pass(owner, segs, dist, s_vert[segs] + t * np.sqrt(seg_len2[segs]), dist[k], near, reach, period_m)
    best_seg = segs[k]
    seg_len = np.sqrt(seg_len2[best_seg])
    cross = seg[best_seg, 0] * rel[k, 1] - seg[best_seg, 1] * rel[k, 0]
    sign = np.where(cross > 0, 1.0, np.where(cross < 0, -1.0, 1.0))
    return PathProjection(
        arclength_m=s_vert[best_seg] + t[k] * seg_len,
        cross_track_m=sign * dist[k],
        segment=best_seg.astype(np.int64),
    )


def _nearest_pass(
    owner: np.ndarray,
    segs: np.ndarray,
    dist: np.ndarray,
    arc: np.ndarray,
    dmin: np.ndarray,
    near: np.ndarray,
    reach: float,
    period_m: float | None,
) -> np.ndarray:
    """Per point, the (point, segment) pair of the pass within ``reach`` whose foot lies nearest ``near`` (arc).

    Pairs are sorted by point, then segment. A pass is a run of consecutive kept segments; it is represented by its
    nearest segment (first on ties), and passes are ranked by arc difference, then distance, then segment.
    """
    idx = np.flatnonzero(dist <= dmin[owner] + reach + 1e-12)
    o, sg = owner[idx], segs[idx]
    new_run = np.ones(idx.size, dtype=bool)
    new_run[1:] = (o[1:] != o[:-1]) | (sg[1:] != sg[:-1] + 1)
    run = np.cumsum(new_run) - 1
    order = np.lexsort((sg, dist[idx], run))
    rep = idx[order[np.searchsorted(run[order], np.arange(run[-1] + 1), side="left")]]
    gap = arc_difference_m(arc[rep], near[owner[rep]], period_m)
    pick = np.lexsort((segs[rep], dist[rep], gap, owner[rep]))
    first = np.searchsorted(owner[rep][pick], np.arange(near.shape[0]), side="left")
    return rep[pick[first]]


def track_errors(
    est_xy: np.ndarray, gt_xy: np.ndarray, path_xy: np.ndarray, pass_radius_m: float = PASS_RADIUS_M
) -> tuple[np.ndarray, np.ndarray]:
    """Along-track error and signed cross-track offset of estimates against the reference route (module docstring).

    The ground truth is projected onto the route's nearest point (arc ``s_gt``); the estimate onto the pass nearest
    ``s_gt`` (:func:`project_to_path` with ``near_arclength_m``); the along-track error is the arc difference,
    wrapped on a closed route.

    Parameters
    ----------
    est_xy, gt_xy : ndarray, shape (N, 2) or (N, 3)
        Estimated and true positions, metres.
    path_xy : ndarray, shape (n, 2) or (n, 3)
        Reference route, metres.
    pass_radius_m : float
        See :func:`project_to_path`.

    Returns
    -------
    along_m, cross_m : ndarray, shape (N,)
        ``|s(est) − s(gt)|`` (m) and the estimate's signed offset from its pass (m, left positive); NaN where either
        position is not finite.
    """
    e = _xy("est_xy", est_xy)
    g = _xy("gt_xy", gt_xy)
    if e.shape != g.shape:
        raise VprfuseError(f"metrics: arguments 'est_xy' {e.shape} and 'gt_xy' {g.shape} must have the same shape")
    along = np.full(e.shape[0], np.nan)
    cross = np.full(e.shape[0], np.nan)
    ok = np.isfinite(e).all(axis=1) & np.isfinite(g).all(axis=1)
    if ok.any():
        period = route_period_m(path_xy)
        s_gt = project_to_path(g[ok], path_xy).arclength_m
        proj = project_to_path(e[ok], path_xy, s_gt, pass_radius_m, period)
        along[ok] = arc_difference_m(proj.arclength_m, s_gt, period)
        cross[ok] = proj.cross_track_m
    return along, cross


def along_track_error_m(
    est_xy: np.ndarray, gt_xy: np.ndarray, path_xy: np.ndarray, pass_radius_m: float = PASS_RADIUS_M
) -> np.ndarray:
    """``|s(est) − s(gt)|`` along the reference route, shape (N,), metres (NaN stays NaN): :func:`track_errors`.

    Parameters
    ----------
    est_xy, gt_xy : ndarray, shape (N, 2) or (N, 3)
        Estimated and true positions, metres.
    path_xy : ndarray, shape (n, 2) or (n, 3)
        Reference route, metres.
    pass_radius_m : float
        See :func:`project_to_path`.
    """
    return track_errors(est_xy, gt_xy, path_xy, pass_radius_m)[0]


def along_track_from_arclength_m(s_est_m: np.ndarray, gt_xy: np.ndarray, path_xy: np.ndarray) -> np.ndarray:
    """Along-track error (m) of estimates given as arc lengths of the route (a topometric filter's), shape (N,).

    The ground truth is projected onto the route's nearest point; the difference wraps on a closed route, as in
    :func:`track_errors`.
    """
    s = np.asarray(s_est_m, dtype=np.float64)
    g = _xy("gt_xy", gt_xy)
    if s.shape != (g.shape[0],):
        raise VprfuseError(f"metrics: argument 's_est_m' must have shape ({g.shape[0]},), got {s.shape}")
    return arc_difference_m(s, project_to_path(g, path_xy).arclength_m, route_period_m(path_xy))


def along_track_error_index_m(
    true_index: np.ndarray, est_index: np.ndarray, ref_arclength_m: np.ndarray, period_m: float | None = None
) -> np.ndarray:
    """The authors' Experiment-2 error ``|s_ref[true] − s_ref[est]|`` (docs/paper.md §6.7), shape (N,), metres.

    On a closed route (``period_m``, :func:`route_period_m`) the difference wraps around the loop.

    Parameters
    ----------
    true_index : ndarray of int, shape (N,)
        Reference frame nearest each query's ground truth.
    est_index : ndarray of int, shape (N,)
        Estimated reference frame, -1 = no estimate (gives NaN).
    ref_arclength_m : ndarray, shape (n_ref,)
        Reference ground-truth arc length, metres.
    """
    s_ref = np.asarray(ref_arclength_m, dtype=np.float64)
    t = np.asarray(true_index, dtype=np.int64)
    e = np.asarray(est_index, dtype=np.int64)
    if t.shape != e.shape:
        raise VprfuseError(f"metrics: 'true_index' {t.shape} and 'est_index' {e.shape} must have the same shape")
    if np.any(t < 0) or np.any(t >= s_ref.size) or np.any(e >= s_ref.size):
        raise VprfuseError(f"metrics: reference indices must lie in [0, {s_ref.size}) (est_index may be -1)")
    out = np.full(t.shape, np.nan)
    ok = e >= 0
    out[ok] = arc_difference_m(s_ref[t[ok]], s_ref[e[ok]], period_m)
    return out


def ape_statistics(est_xy: np.ndarray, gt_xy: np.ndarray) -> dict[str, float]:
    """Unaligned absolute position error (translation, planar): rmse, mean, median, max in metres.

    No alignment is applied: VPR fixes live in the map frame, and aligning would hide a global bias. Rows with NaN
    are ignored; with none left every statistic is NaN.
    """
    e = _xy("est_xy", est_xy)
    g = _xy("gt_xy", gt_xy)
    err = np.hypot(e[:, 0] - g[:, 0], e[:, 1] - g[:, 1])
    err = err[np.isfinite(err)]
    if err.size == 0:
        return {"rmse": np.nan, "mean": np.nan, "median": np.nan, "max": np.nan}
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mean": float(err.mean()),
        "median": float(np.median(err)),
        "max": float(err.max()),
    }


def rpe_per_distance(est_xyyaw: np.ndarray, gt_xyyaw: np.ndarray, delta_m: float) -> dict[str, float]:
    """Relative position error over ``delta_m`` of travel (translation part, planar), as evo's RPE computes it.

    The frames given are the ones compared (pass only localized frames in the scoring window): pairs are consecutive
    frames ``(i, j)`` where the ground-truth path walked from ``i`` first reaches ``delta_m`` (evo's
    ``filter_pairs_by_path``, consecutive pairs, with ``pairs_from_reference``), and each pair's error is the
    translation of ``(gt_i^-1 gt_j)^-1 (est_i^-1 est_j)``. ``evo_rpe tum ground_truth.tum est.tum --delta 10
    --delta_unit m --pairs_from_reference`` gives the same figures on vprfuse's TUM files.

    Parameters
    ----------
    est_xyyaw, gt_xyyaw : ndarray, shape (N, 3)
        Estimated and true poses (x m, y m, yaw rad), finite, in time order.
    delta_m : float
        Path distance per pair, metres (> 0).

    Returns
    -------
    dict of str to float
        ``rmse``, ``mean``, ``max`` (m) and ``pairs`` (their number); NaN statistics with fewer than two frames or
        a path shorter than ``delta_m``.
    """
    if not delta_m > 0:
        raise VprfuseError(f"metrics: argument 'delta_m' must be a positive distance in metres, got {delta_m!r}")
    e = np.asarray(est_xyyaw, dtype=np.float64)
    g = np.asarray(gt_xyyaw, dtype=np.float64)
    if e.shape != g.shape or e.ndim != 2 or e.shape[1] != 3:
        raise VprfuseError(f"metrics: 'est_xyyaw' {e.shape} and 'gt_xyyaw' {g.shape} must both have shape (N, 3)")
    ids = [0] if len(g) else []
    walked = 0.0
    steps = np.hypot(*np.diff(g[:, :2], axis=0).T) if len(g) > 1 else np.zeros(0)
    for k, step in enumerate(steps.tolist(), start=1):  # evo's loop: the walk restarts at each chosen frame
        walked += step
        if walked >= delta_m:
            ids.append(k)
            walked = 0.0
    if len(ids) < 2:
        return {"rmse": np.nan, "mean": np.nan, "max": np.nan, "pairs": 0.0}
    i, j = np.asarray(ids[:-1]), np.asarray(ids[1:])
    err_pose = between(between(g[i], g[j]), between(e[i], e[j]))
    err = np.hypot(err_pose[:, 0], err_pose[:, 1])
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mean": float(err.mean()),
        "max": float(err.max()),
        "pairs": float(err.size),
    }


# ---------------------------------------------------------------------------------------------------------------------
# classification-style metrics
# ---------------------------------------------------------------------------------------------------------------------
def _ratio(num: int, den: int) -> float:
    return float(num) / float(den) if den > 0 else float("nan")


def history_possible(in_tolerance: np.ndarray, window_start: np.ndarray) -> np.ndarray:
    """Experiment-2 ``possible_j``: some in-tolerance match among queries ``[s_j, j)`` (docs/paper.md §6.8).

    The decision frame itself is excluded, as in the authors' ``create_confusion_columns`` (while the HoQ estimate
    window includes it).

    Parameters
    ----------
    in_tolerance : ndarray of bool, shape (N,)
        Per-query ground truth of the VPR match (Exp-2 uses ``error < tolerance``).
    window_start : ndarray of int, shape (N,)
        Window start per frame (:func:`vprfuse.fusion.core.hoq.hoq_windows`).
    """
    g = np.asarray(in_tolerance, dtype=bool)
    s = np.asarray(window_start, dtype=np.int64)
    c = np.concatenate([[0], np.cumsum(g)])
    j = np.arange(g.shape[0])
    return (c[j] - c[s]) > 0


# ---------------------------------------------------------------------------------------------------------------------
# per-frame evaluation and summary
# ---------------------------------------------------------------------------------------------------------------------
@dataclass
class FrameEvaluation:
    """Per-frame results of one estimate against one query's ground truth (all arrays shape (N,)).

    Attributes
    ----------
    evaluated : bool
        Decision frames (from the first HoQ decision index on); every statistic uses only these.
    localized : bool
        The estimate has a finite position.
    along_track_m, cross_track_m, position_error_m : float
        Along-track error (m), signed cross-track offset of the estimate from the route (m, left positive) and
        planar position error (m); NaN where not localized.
    position_sigma_m : float
        The estimate's own 1-sigma position uncertainty (m); NaN where not localized or not given.
    possible : bool
        Experiment-2 ``possible`` (a ground-truth in-tolerance match, strict ``<``, in the history window).
    fix_accepted, fix_label : bool
        The gate's verdict on the frame's VPR match and the match's label (``<=`` tolerance).
    tolerance_m : float
        Localization tolerance, metres.
    along_track_form : str
        ``"index"`` (authors' ``|s_ref[true] − s_ref[est]|``) or ``"polyline"``.
    """

    evaluated: np.ndarray
    localized: np.ndarray
    along_track_m: np.ndarray
    cross_track_m: np.ndarray
    position_error_m: np.ndarray
    position_sigma_m: np.ndarray
    possible: np.ndarray
    fix_accepted: np.ndarray
    fix_label: np.ndarray
    tolerance_m: float
    along_track_form: str


def _resolve_gate(estimate: Estimate, obs: VPRObservations, gate: str | None) -> str:
    if gate is not None:
        return gate
    g = estimate.info.get("gate") if isinstance(estimate.info, dict) else None
    if isinstance(g, str) and g in obs.verdicts:
        return g
    return "monitor" if "monitor" in obs.verdicts else "vpr"


def evaluate_frames(
    estimate: Estimate,
    obs: VPRObservations,
    history_m: float = 1.5,
    start_m: float = 10.0,
    gate: str | None = None,
    along_track: str = "polyline",
) -> FrameEvaluation:
    """Per-frame errors and labels of ``estimate`` on ``obs``; see :func:`evaluate` for the parameters."""
    n = len(obs)
    if obs.gt_xyyaw is None:
        raise VprfuseError("observations: field 'gt_xyyaw' is missing; metrics need the query ground truth")
    if len(estimate) != n or np.asarray(estimate.xyyaw).shape != (n, 3) or np.asarray(estimate.localized).shape != (n,):
        raise VprfuseError(
            f"estimate: fields 'times_s', 'xyyaw', 'localized' must have {n} rows (one per query frame), got "
            f"{len(estimate)}, {np.asarray(estimate.xyyaw).shape}, {np.asarray(estimate.localized).shape}"
        )
    if along_track not in ("auto", "index", "polyline"):
        raise VprfuseError(
            f"metrics: argument 'along_track' must be 'auto', 'index' or 'polyline', got {along_track!r}"
        )
    form = along_track
    if form == "auto":
        form = "index" if estimate.ref_index is not None else "polyline"
    if form == "index" and estimate.ref_index is None:
        raise VprfuseError("estimate: field 'ref_index' is missing; along_track='index' needs a HoQ-style estimate")

    xy = np.asarray(estimate.xyyaw, dtype=np.float64)[:, :2]
    localized = np.asarray(estimate.localized, dtype=bool) & np.isfinite(xy).all(axis=1)
    gt_xy = obs.gt_xyyaw[:, :2]
    ref_xy = obs.ref_xyyaw[:, :2]
    s_ref = obs.ref_arclength_m

    j0 = first_decision_index(obs.odometer_m, history_m, start_m)
    evaluated = np.arange(n) >= j0

    true_index = nearest_index(gt_xy, ref_xy)
    ref_error = np.hypot(*(ref_xy[true_index] - ref_xy[obs.match_index]).T)  # reference-to-reference, docs/paper.md §2
    possible = history_possible(ref_error < obs.tolerance_m, hoq_windows(obs.odometer_m, history_m))

    along = np.full(n, np.nan)
    cross = np.full(n, np.nan)
    pos_err = np.full(n, np.nan)
    sigma = np.full(n, np.nan)
    if estimate.position_sigma_m is not None:
        given = np.asarray(estimate.position_sigma_m, dtype=np.float64)
        if given.shape != (n,):
            raise VprfuseError(f"estimate: field 'position_sigma_m' must have shape ({n},), got {given.shape}")
        sigma[localized] = given[localized]
    if localized.any():
        poly_along, cross[localized] = track_errors(xy[localized], gt_xy[localized], ref_xy)
        pos_err[localized] = np.hypot(*(xy[localized] - gt_xy[localized]).T)
        if form == "index":
            ref_index = np.asarray(estimate.ref_index, dtype=np.int64)
            if ref_index.shape != (n,) or np.any(ref_index[localized] < 0):
                raise VprfuseError("estimate: field 'ref_index' must be (N,) and >= 0 on every localized frame")
            period = route_period_m(ref_xy)
            along[localized] = along_track_error_index_m(true_index[localized], ref_index[localized], s_ref, period)
        else:
            along[localized] = poly_along
    return FrameEvaluation(
        evaluated=evaluated,
        localized=localized,
        along_track_m=along,
        cross_track_m=cross,
        position_error_m=pos_err,
        position_sigma_m=sigma,
        possible=possible,
        fix_accepted=obs.gate(_resolve_gate(estimate, obs, gate), estimate.mode).copy(),
        fix_label=ref_error <= obs.tolerance_m,
        tolerance_m=float(obs.tolerance_m),
        along_track_form=form,
    )


def unscorable_reason(
    odometer_m: np.ndarray, has_ground_truth: bool = True, history_m: float = 1.5, start_m: float = 10.0
) -> str | None:
    """Why no localization of a query can be scored, or None when it can (checkable before any localization).

    Parameters
    ----------
    odometer_m : ndarray, shape (N,)
        The query's cumulative wheel-odometry path length, metres.
    has_ground_truth : bool
        Whether the query has ground-truth poses.
    history_m, start_m : float
        As in :func:`evaluate`: scoring starts after :func:`~vprfuse.fusion.core.hoq.first_decision_index`.
    """
    if not has_ground_truth:
        return "the query has no ground truth, so its estimate cannot be scored"
    w = np.asarray(odometer_m, dtype=np.float64)
    if w.size == 0:
        return "the query has no frames"
    # a query that never drives the evaluation start (one standing still included: every frame ties for "nearest
    # to start_m", and the first decision index is then 1) has nothing to score
    if first_decision_index(w, history_m, start_m) >= w.size or w[-1] - w[0] < max(start_m, history_m):
        return (
            f"the query is {w[-1]:.1f} m long (wheel odometry) and scoring starts after "
            f"{max(start_m, history_m):g} m, so no frame is evaluated"
        )
    return None


def _stat(x: np.ndarray, fn) -> float:
    return float(fn(x)) if x.size else float("nan")


def summarize(frames: Sequence[FrameEvaluation]) -> dict[str, float]:
    """Pool per-frame evaluations (e.g. the four test sets of an experiment) into the :func:`evaluate` dict.

    Errors are over evaluated, localized frames; counts are summed before any ratio is taken.
    """
    if len(frames) == 0:
        raise VprfuseError("metrics: nothing to summarize (no frame evaluations given)")

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(f, name)[f.evaluated] for f in frames])

    loc = cat("localized")
    along = cat("along_track_m")[loc]
    cross = np.abs(cat("cross_track_m")[loc])
    pos = cat("position_error_m")[loc]
    sig = cat("position_sigma_m")[loc]
    has_sig = np.isfinite(sig) & (sig >= 0)
    tol = np.concatenate([np.full(int(f.evaluated.sum()), f.tolerance_m) for f in frames])[loc]
    # Experiment 2 counts a localization as a positive and "a correct match lay in the history" as in tolerance
    pr = confusion(loc, cat("possible"))
    fix = confusion(cat("fix_accepted"), cat("fix_label"))
    n_eval = int(loc.size)
    return {
        "along_track_mean_m": _stat(along, np.mean),
        "along_track_median_m": _stat(along, np.median),
        "along_track_max_m": _stat(along, np.max),
        "cross_track_mean_m": _stat(cross, np.mean),
        "cross_track_max_m": _stat(cross, np.max),
        "ape_rmse_m": _stat(pos, lambda e: np.sqrt(np.mean(e**2))),
        "ape_mean_m": _stat(pos, np.mean),
        "ape_median_m": _stat(pos, np.median),
        "ape_max_m": _stat(pos, np.max),
        "precision": pr.precision,
        "recall": pr.recall,
        "strict_precision": _ratio(int(np.sum(along < tol)), int(along.size)),
        "localized_fraction": _ratio(int(loc.sum()), n_eval) if n_eval else float("nan"),
        "fix_precision": fix.precision,
        "fix_recall": fix.recall,
        "fix_query_recall": fix.query_recall,
        "position_sigma_median_m": _stat(sig[has_sig], np.median),
        "within_3_sigma": _ratio(int(np.sum(pos[has_sig] <= 3.0 * sig[has_sig])), int(has_sig.sum())),
        "n_frames": float(n_eval),
        "n_localized": float(loc.sum()),
    }


def evaluate(
    estimate: Estimate,
    obs: VPRObservations,
    history_m: float = 1.5,
    start_m: float = 10.0,
    gate: str | None = None,
    along_track: str = "polyline",
) -> dict[str, float]:
    """Score one estimate against the query ground truth ``obs.gt_xyyaw``.

    Parameters
    ----------
    estimate : Estimate
        The localizer's output, N frames.
    obs : VPRObservations
        What it was given (with ``gt_xyyaw``).
    history_m, start_m : float
        HoQ window and start offset, metres: define the evaluated frames (from the first decision index) and the
        Experiment-2 ``possible`` window.
    gate : str, optional
        Verdicts scored by the ``fix_*`` metrics; default ``estimate.info["gate"]`` when present, else
        ``"monitor"`` when computed, else ``"vpr"``.
    along_track : {"auto", "index", "polyline"}
        ``"index"`` = the authors' ``|s_ref[true] − s_ref[est]|`` (needs ``estimate.ref_index``), ``"polyline"`` =
        projection of estimate and ground truth onto the reference route: the default, as in ``compare``, so every
        policy is scored alike; ``"auto"`` picks ``"index"`` when the estimate carries ``ref_index``.

    Returns
    -------
    dict of str to float
        ``along_track_{mean,median,max}_m``, ``cross_track_mean_m`` (mean |signed offset| of the estimate from the
        route) and ``cross_track_max_m``, ``ape_{rmse,mean,median,max}_m`` (unaligned, planar), ``precision`` and
        ``recall`` (Experiment 2, §6.8), ``strict_precision`` (share of localized frames with along-track error
        < tolerance), ``localized_fraction``, ``fix_precision``, ``fix_recall`` and ``fix_query_recall`` (the gate's
        accepted fixes, labels ``<=`` tolerance; recall = accepted share of the in-tolerance fixes, query recall =
        the authors' TP / (TP + every rejected query), :mod:`vprfuse.integrity.precision_recall`),
        ``position_sigma_median_m`` (the estimate's median own sigma) and ``within_3_sigma`` (share of the frames
        with a sigma whose position error is at most 3 sigma: :data:`WITHIN_3_SIGMA_EXPECTED`, 0.989, when the
        sigma is honest; far less when the estimate is over-confident), ``n_frames`` (evaluated) and
        ``n_localized``. Errors are NaN when nothing is localized.
    """
    return summarize([evaluate_frames(estimate, obs, history_m, start_m, gate, along_track)])
