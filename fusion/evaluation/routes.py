"""The long-route test cases: a Nordland segment (real images), a long synthetic route with drifting odometry, and
kidnapped-robot variants of any log (the simulated route logs without images are
:func:`vprfuse.fusion.evaluation.simulation.simulate_route_log`).

All come as :class:`~vprfuse.fusion.core.observations.VPRObservations` with the monitor's verdicts and probability,
the ground-truth ``oracle`` gate and the nearest-reference candidates the topometric policies read.

Nordland (``docs/topometric.md``): the MLP is trained on places 0-1787 (odometry seed 1) and the localizers are
tested on places 1788-3575 (seed 2), HOG descriptors, tolerance 1.5 m; ``odometry="better"`` draws the test route's
odometry with 1 % scale error and 0.02 deg/m heading drift instead of the loader's 1-2 % and 0.1-0.4 deg/m.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from vprfuse.datasets.descriptors import get_descriptor
from vprfuse.datasets.synthetic import TraversePair
from vprfuse.errors import ConfigError
from vprfuse.fusion.core import se2
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.core.observe import DEFAULT_CANDIDATES, observe

__all__ = [
    "NORDLAND_ODOMETRY",
    "nordland_pair",
    "image_gap",
    "kidnap",
    "nordland_route",
    "relocalization_distance_m",
    "start_midway",
    "synthetic_route",
    "train_route_monitor",
]

#: Odometry error settings of the Nordland test route: ``None`` draws the loader's defaults.
NORDLAND_ODOMETRY: dict[str, dict[str, float] | None] = {
    "default": None,
    "better": {"scale_error": 0.01, "heading_drift_rad_per_m": float(np.deg2rad(0.02))},
}


def _describe(pair: TraversePair, descriptor: str) -> TraversePair:
    desc = get_descriptor(descriptor)
    for tr in (pair.reference, pair.query):
        if tr.descriptors is None:
            tr.descriptors = desc.compute(tr.images)
            tr.metadata["descriptor"] = desc.name
    return pair


def nordland_pair(
    start: int,
    seed: int,
    n_places: int = 1788,
    odometry: str = "default",
    descriptor: str = "hog",
    seasons: tuple[str, str] = ("summer", "winter"),
) -> TraversePair:
    """Places ``start .. start + n_places - 1`` of Nordland with descriptors; ``seasons``: (reference, query)."""
    from vprfuse.datasets.public import load_nordland_pair

    if odometry not in NORDLAND_ODOMETRY:
        raise ConfigError(f"argument 'odometry': expected one of {sorted(NORDLAND_ODOMETRY)}, got {odometry!r}")
    reference, query = seasons
    pair = load_nordland_pair(
        n_places=n_places,
        start=start,
        seed=seed,
        odometry=NORDLAND_ODOMETRY[odometry],
        reference=reference,
        query=query,
    )
    return _describe(pair, descriptor)


def train_route_monitor(
    pairs: list[TraversePair], epochs: int = 50, alpha: float = 1.0, seed: int = 0, progress: bool = False
):
    """The paper's MLP monitor (192 features, threshold 0.5) trained on ``pairs``; ``alpha = 1`` weighs both classes
    alike, the setting under which it accepts at 0.65 precision on the Nordland test route (most matches wrong)."""
    from vprfuse.integrity.training import train_monitor

    triples = [(p.reference, p.query, p.tolerance_m) for p in pairs]
    monitor, _ = train_monitor(triples, preset="paper", alpha=alpha, epochs=epochs, seed=seed, progress=progress)
    return monitor


def _observe(
    pair: TraversePair, monitor: Any, candidates: int, metadata: Mapping[str, Any], standardise: bool = False
) -> VPRObservations:
    return observe(
        pair.reference,
        pair.query,
        {"monitor": monitor},
        pair.tolerance_m,
        metadata={"route": pair.name, **metadata},
        candidates=candidates,
        standardise=standardise,
    )


def nordland_route(
    odometry: str = "default",
    monitor: Any = None,
    n_places: int = 1788,
    start: int = 1788,
    seed: int = 2,
    candidates: int = DEFAULT_CANDIDATES,
    epochs: int = 50,
    descriptor: str = "hog",
    seasons: tuple[str, str] = ("summer", "winter"),
    standardise: bool = False,
) -> VPRObservations:
    """The Nordland test route as observations (see the module docstring).

    Parameters
    ----------
    odometry : {"default", "better"}
    monitor : Monitor, optional
        Default: the MLP trained on places ``0 .. n_places - 1`` (seed 1) with :func:`train_route_monitor`.
    n_places, start, seed : int
        The test segment and its odometry seed.
    candidates : int
        Nearest references kept per frame.
    epochs : int
        Training epochs of the default monitor.
    descriptor : str
        Image descriptor (the monitor's).
    seasons : (str, str)
        Reference and query season; the default monitor is trained on the same pair.
    standardise : bool
        Standardised candidates (:func:`~vprfuse.fusion.core.observe.observe`).
    """
    if monitor is None:
        train = nordland_pair(0, 1, n_places, descriptor=descriptor, seasons=seasons)
        monitor = train_route_monitor([train], epochs=epochs)
    pair = nordland_pair(start, seed, n_places, odometry, descriptor, seasons)
    metadata = {"odometry": odometry, "start_place": start, "seasons": "/".join(seasons)}
    return _observe(pair, monitor, candidates, metadata, standardise)


def synthetic_route(
    length_m: float = 500.0,
    monitor: Any = None,
    preset: str = "campus",
    condition: str = "adverse",
    seed: int = 3,
    candidates: int = DEFAULT_CANDIDATES,
    epochs: int = 20,
    descriptor: str = "hog",
) -> VPRObservations:
    """A long synthetic route (``length_m``, 10 Hz, wheel odometry with scale error and heading drift) as
    observations, with ``descriptor`` descriptors (the monitor's); the default monitor is trained on the
    ``{preset}-train`` world (normal and adverse queries)."""
    from vprfuse.datasets.synthetic import make_pair

    if monitor is None:
        train = [make_pair(f"{preset}-train", c, seed=seed + 100, descriptor=descriptor) for c in ("normal", "adverse")]
        monitor = train_route_monitor(train, epochs=epochs)
    pair = make_pair(preset, condition, seed=seed, length_m=length_m, descriptor=descriptor)
    return _observe(pair, monitor, candidates, {"length_m": float(length_m)})


# ---------------------------------------------------------------------------------------------------------------------
# kidnapped-robot cases
# ---------------------------------------------------------------------------------------------------------------------
def start_midway(obs: VPRObservations, frame: int) -> VPRObservations:
    """The log from ``frame`` on: the robot starts somewhere along the route, with no hint of where."""
    return obs.subset(slice(int(frame), None))


def image_gap(obs: VPRObservations, start_m: float, gap_m: float) -> tuple[VPRObservations, int]:
    """The log without its frames over ``[start_m, start_m + gap_m)`` of odometry (the camera was off; odometry
    still integrates across the gap); and the index, in the new log, of the first frame after the gap."""
    odo = obs.odometer_m
    keep = (odo < start_m) | (odo >= start_m + gap_m)
    frames = np.flatnonzero(keep)
    return obs.subset(frames), int(np.searchsorted(frames, np.flatnonzero(odo >= start_m + gap_m)[0]))


def kidnap(obs: VPRObservations, start_m: float, jump_m: float) -> tuple[VPRObservations, int]:
    """The robot is carried ``jump_m`` along the route from ``start_m`` of odometry: the frames in between are gone
    and the odometry carries on as if it had not moved (its step across the jump is the step before it); and the
    index of the first frame after the jump."""
    odo = obs.odometer_m
    after = np.flatnonzero(odo >= start_m + jump_m)[0]
    before = np.flatnonzero(odo < start_m)
    frames = np.concatenate([before, np.arange(after, len(obs))])
    steps = se2.increments(obs.odom_xyyaw[frames])
    cut = len(before) - 1  # the step from the last frame before to the first after
    steps[cut] = se2.between(obs.odom_xyyaw[before[-1] - 1], obs.odom_xyyaw[before[-1]])
    odom = np.vstack([obs.odom_xyyaw[frames[0]][None], np.zeros((len(steps), 3))])
    for i, st in enumerate(steps):
        odom[i + 1] = se2.compose(odom[i], st)
    return obs.subset(frames, odom_xyyaw=odom), len(before)


def relocalization_distance_m(
    along_track_m: np.ndarray, odometer_m: np.ndarray, event: int, tolerance_m: float, hold_m: float = 20.0
) -> float:
    """Odometry travelled from frame ``event`` to the first frame from which the along-track error stays within
    ``tolerance_m`` for ``hold_m`` metres (or to the end of the log); NaN errors count as outside; inf: never."""
    ok = np.nan_to_num(np.asarray(along_track_m, dtype=np.float64), nan=np.inf) <= tolerance_m
    odo = np.asarray(odometer_m, dtype=np.float64)
    # bad[i]: frames before i that are outside; a run [f, end) is clean when no bad frame lies in it
    bad = np.concatenate([[0], np.cumsum(~ok)])
    for f in np.flatnonzero(ok[event:]) + event:
        end = int(np.searchsorted(odo, odo[f] + hold_m, side="left"))
        if bad[min(end, len(ok))] - bad[f] == 0:
            return float(odo[f] - odo[event])
    return float("inf")
