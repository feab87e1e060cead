"""Traverses: driving a route at 10 Hz, rendering the camera's view of the panorama, wheel odometry and ground truth;
:func:`make_pair` puts a reference and a query traverse of one world together."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from vprfuse.angles import wrap_angle
from vprfuse.datasets.synthetic.appearance import _make_world, _World
from vprfuse.datasets.synthetic.conditions import _CONDITION_PARAMS, _REFERENCE, _apply_condition, _changed_panorama
from vprfuse.datasets.synthetic.fields import _smooth_noise
from vprfuse.datasets.synthetic.odometry import simulate_wheel_odometry
from vprfuse.datasets.synthetic.presets import CONDITIONS, IMAGE_HW, PresetSpec, _check_seed, _rng, preset_spec
from vprfuse.datasets.synthetic.routes import Route
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError

__all__ = ["TraversePair", "make_pair"]

_HFOV_RAD = np.deg2rad(72.0)  # the paper's Occam camera
_FOCAL_PX = (IMAGE_HW[1] / 2) / np.tan(_HFOV_RAD / 2)
_T0_S = 1_700_000_000.0  # first stamp of a reference traverse (a plausible ROS time)


def _drive(
    route: Route, spec: PresetSpec, rng: np.random.Generator, s_start: float, s_end: float, lateral_sigma: float
) -> dict[str, np.ndarray]:
    """Arc length, lateral offset and poses at 10 Hz from ``s_start`` to ``s_end`` (m along the route)."""
    dt = 1.0 / spec.rate_hz
    n_max = int(np.ceil((s_end - s_start) / (0.3 * spec.speed_mps) / dt)) + 2
    speed = spec.speed_mps * (1.0 + 0.12 * _smooth_noise(rng, n_max, 4.0 / dt))
    speed = np.clip(speed, 0.6 * spec.speed_mps, 1.4 * spec.speed_mps)
    s = s_start + np.concatenate([[0.0], np.cumsum(speed[:-1] * dt)])
    n = int(np.searchsorted(s, s_end))
    s = s[:n]
    # Lateral deviation: smooth along the route (correlation ~4 m), so heading follows it gently.
    lat = lateral_sigma * _smooth_noise(rng, n, 4.0 / (spec.speed_mps * dt))
    centre, tangent_yaw = route.at(s)
    normal = np.column_stack([-np.sin(tangent_yaw), np.cos(tangent_yaw)])
    xy = centre + lat[:, None] * normal
    # Ground-truth heading = direction of travel (a wheeled robot does not slip sideways).
    d = np.gradient(xy, axis=0)
    yaw = wrap_angle(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))
    jitter = rng.uniform(-0.002, 0.002, size=n)
    times = np.arange(n) * dt + jitter
    return {"s": s, "lat": lat, "xy": xy, "yaw": yaw, "route_yaw": tangent_yaw, "times": times}


def _render(
    pano: np.ndarray, spec: PresetSpec, s: np.ndarray, lat: np.ndarray, dyaw: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Float32 images ``(N, 32, 64)``: crops of ``pano`` around each pose (no condition, no noise)."""
    h, w = IMAGE_HW
    rows, n_cols = pano.shape
    margin = 2 * w
    padded = np.ascontiguousarray(np.concatenate([pano[:, -margin:], pano, pano[:, :margin]], axis=1))
    n = len(s)
    shake = 0.4 * rng.standard_normal((n, 2))  # camera vibration, pixels
    cx = margin + np.mod(s * spec.px_per_m, n_cols) + _FOCAL_PX * np.tan(dyaw) + shake[:, 0]
    cy = rows / 2 + shake[:, 1]
    zoom = spec.wall_distance_m / np.maximum(spec.wall_distance_m - lat, 0.2 * spec.wall_distance_m)
    out = np.empty((n, h, w), dtype=np.float32)
    for i in range(n):
        z = zoom[i]
        mat = np.array([[z, 0.0, w / 2 - z * cx[i]], [0.0, z, h / 2 - z * cy[i]]], dtype=np.float64)
        out[i] = cv2.warpAffine(padded, mat, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out


@dataclass(frozen=True)
class TraversePair:
    """A reference traverse and a query traverse of the same route.

    Attributes
    ----------
    reference, query : Traverse
        Both with images, odometry and map-frame ground truth.
    tolerance_m : float
        In-tolerance radius for labels (docs/paper.md §2: reference-to-reference error ``<=`` this).
    preset : str
        ``"office"``, ..., or ``"nordland"`` for :func:`vprfuse.datasets.public.load_nordland_pair`.
    condition : str
        The query's condition (``"normal"``/``"adverse"``, or the seasons for Nordland).
    """

    reference: Traverse
    query: Traverse
    tolerance_m: float
    preset: str
    condition: str

    @property
    def name(self) -> str:
        return f"{self.preset}-{self.condition}"


def _traverse(
    world: _World,
    pano: np.ndarray,
    seed: int,
    stream: int,
    role: str,
    s_range: tuple[float, float],
    cond_name: str,
    cond: dict[str, Any],
    t0: float,
    meta: dict[str, Any],
) -> Traverse:
    spec = world.spec
    rng = [_rng(seed, spec.name, stream, k) for k in range(6)]
    # Adverse queries swerve more (around obstacles and people): condition "lateral_scale".
    lat_sigma = spec.lateral_sigma_m[0 if role == "reference" else 1] * cond.get("lateral_scale", 1.0)
    drive = _drive(world.route, spec, rng[0], s_range[0], s_range[1], lat_sigma)
    gt = np.column_stack([drive["xy"], drive["yaw"]])
    odom, odom_params = simulate_wheel_odometry(gt, rng[1])
    dyaw = wrap_angle(drive["yaw"] - drive["route_yaw"]) + np.deg2rad(0.3) * rng[2].standard_normal(len(gt))
    imgs = _render(pano, spec, drive["s"], drive["lat"], dyaw, rng[2])
    images, events = _apply_condition(imgs, drive["times"], cond, rng[3:6])
    metadata = dict(meta)
    metadata.update(
        {
            "source": f"synthetic:{spec.name}/{cond_name}/{role}",
            "role": role,
            "condition": cond_name,
            "rate_hz": spec.rate_hz,
            "odometry_error": odom_params,
            "image_encoding": "mono8",
            "events": [[k, i0, i1] for k, i0, i1 in events],
            "start_arclength_m": float(drive["s"][0]),
        }
    )
    return Traverse(times_s=t0 + drive["times"], odom_xyyaw=odom, gt_xyyaw=gt, images=images, metadata=metadata)


def make_pair(
    preset: str, condition: str = "normal", seed: int = 0, length_m: float | None = None, descriptor: Any = None
) -> TraversePair:
    """Generate a reference traverse and a query traverse of one synthetic world.

    Parameters
    ----------
    preset : str
        One of :data:`PRESETS`.
    condition : str
        One of :data:`CONDITIONS`; applied to the query only. The reference is recorded under the nominal
        (``normal``) condition.
    seed : int
        Non-negative; same seed, same arrays.
    length_m : float, optional
        Override the route length (m, >= 10) for quick experiments; default the preset's.
    descriptor : str or ImageDescriptor, optional
        When given (e.g. ``"sad"``), fill both traverses' ``descriptors`` with it.

    Returns
    -------
    TraversePair
        Reference (from arc length 0 to the end of the loop) and query (starting 0.2-1.5 m in, stopping 1-3 m
        short of the loop's end), 10 Hz, ~0.5 m/s, uint8 ``(N, 32, 64)`` grey images, wheel odometry and
        ground truth. ``metadata`` records preset, seed, route length, tolerance, odometry error parameters,
        the aliased segments and the query's condition events.
    """
    spec = preset_spec(preset)
    if condition not in CONDITIONS:
        expected = ", ".join(CONDITIONS)
        raise ConfigError(f"argument 'condition': unknown condition {condition!r}; expected one of {expected}")
    seed = _check_seed(seed)
    world = _make_world(preset, seed, length_m)
    length = world.route.length_m
    meta = {
        "preset": preset,
        "seed": seed,
        "route_length_m": length,
        "tolerance_m": spec.tolerance_m,
        "alias_segments_m": [list(p) for p in world.alias_pairs],
    }
    ref_range = (0.0, length - 0.25)
    reference = _traverse(world, world.panorama, seed, 2, "reference", ref_range, "reference", _REFERENCE, _T0_S, meta)
    stream = 3 + CONDITIONS.index(condition)
    cond = _CONDITION_PARAMS[condition]
    q_pano = _changed_panorama(world, _rng(seed, preset, stream, 10), _rng(seed, preset, stream, 11), cond)
    q_rng = _rng(seed, preset, stream, 12)
    s_range = (q_rng.uniform(0.2, 1.5), length - q_rng.uniform(1.0, 3.0))
    t0 = _T0_S + 86_400.0 * (1 + CONDITIONS.index(condition))
    query = _traverse(world, q_pano, seed, stream, "query", s_range, condition, cond, t0, meta)
    if descriptor is not None:
        from vprfuse.datasets.descriptors import get_descriptor

        desc = get_descriptor(descriptor)
        for tr in (reference, query):
            tr.descriptors = desc.compute(tr.images)
            tr.metadata["descriptor"] = desc.name
    return TraversePair(reference, query, tolerance_m=spec.tolerance_m, preset=preset, condition=condition)
