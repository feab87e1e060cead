"""Procedurally generated worlds: routes, rendered camera images, wheel odometry and ground truth.

A stand-in for the paper's Office and Campus data (Claxton et al. 2024, §IV): a closed route (an indoor loop of
corridors or an outdoor loop), a panoramic texture painted along it, and traverses that drive the route at
10 Hz and about 0.5 m/s with a small lateral deviation. Each frame's image is a crop of the panorama around the
camera's arc length along the route, shifted by its heading offset and zoomed by its lateral offset (closer to
the wall = larger), so neighbouring places look alike and distant ones differ. Both the reference and the query
traverse see the same world; the query sees it under a *condition*:

``normal``
    Slight lighting change, a few moved static objects, rare passers-by, sensor noise.
``adverse``
    Slowly changing lighting (time of day: gain and gamma), an uneven illumination field, many moved static
    objects, and bursts of glare, camera occlusion, dynamic objects and motion blur, with stronger noise.

Perceptual aliasing is built in: a share of the route consists of segment pairs, tens of metres apart, painted
identically (repeated corridor bays, identical façades), so most VPR failures are gross, as in the paper.

Everything is deterministic for ``(preset, seed)``: randomness comes only from :class:`numpy.random.Generator`
streams spawned from ``SeedSequence(seed, spawn_key=(preset, stream))``. A seed draws a whole world per preset
(route shape and appearance), and the four presets never share one. Within one seed, the reference traverse is
the same for both conditions, so ``normal`` and ``adverse`` differ only in the query.

Presets (route lengths from the paper): ``office`` ≈70 m and ``office-train`` ≈60 m indoor loops (tolerance
0.5 m), ``campus`` ≈160 m and ``campus-train`` ≈210 m outdoor loops (tolerance 1.0 m). ``corridor`` (120 m) and
``corridor-train`` (110 m) are the hard indoor world: two pairs of copied 20 m stretches cover two thirds of the
loop and the route starts inside one, so a wrong match lands on the copy and agrees with its neighbours; under the
adverse query about a third of HOG matches are in tolerance (docs/hard_world.md).

The package's modules, one concern each: :mod:`~vprfuse.datasets.synthetic.presets` (the worlds' parameters and
seeded streams), :mod:`~vprfuse.datasets.synthetic.routes` (geometry), :mod:`~vprfuse.datasets.synthetic.appearance`
(painting and aliasing), :mod:`~vprfuse.datasets.synthetic.conditions` (what changes for the query),
:mod:`~vprfuse.datasets.synthetic.odometry`, :mod:`~vprfuse.datasets.synthetic.traverses` (driving, rendering,
pairs) and :mod:`~vprfuse.datasets.synthetic.writer` (bags on disk).
"""

from __future__ import annotations

from vprfuse.datasets.synthetic.odometry import dead_reckon, simulate_wheel_odometry
from vprfuse.datasets.synthetic.presets import CONDITIONS, PRESETS, PresetSpec, preset_spec
from vprfuse.datasets.synthetic.routes import Route, make_route
from vprfuse.datasets.synthetic.traverses import TraversePair, make_pair
from vprfuse.datasets.synthetic.writer import write_world

__all__ = [
    "PRESETS",
    "CONDITIONS",
    "PresetSpec",
    "Route",
    "TraversePair",
    "preset_spec",
    "make_route",
    "make_pair",
    "dead_reckon",
    "simulate_wheel_odometry",
    "write_world",
]
