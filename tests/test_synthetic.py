"""Synthetic worlds: determinism, route geometry and speed, odometry errors, VPR behaviour, bag export."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vprfuse.datasets.descriptors import get_descriptor
from vprfuse.datasets.synthetic import (
    CONDITIONS,
    PRESETS,
    TraversePair,
    dead_reckon,
    make_pair,
    make_route,
    preset_spec,
    simulate_wheel_odometry,
    write_world,
)
from vprfuse.datasets.traverse import Traverse, path_length_m
from vprfuse.errors import VprfuseError


def _in_tolerance(pair: TraversePair, descriptor: str) -> tuple[np.ndarray, np.ndarray]:
    """docs/paper.md §2 labels of the best match (numpy here: datasets must not import integrity); (labels, error_m)."""
    d = get_descriptor(descriptor)
    q, r = d.compute(pair.query.images), d.compute(pair.reference.images)
    m = np.argmin(2.0 - 2.0 * q.astype(np.float64) @ r.T.astype(np.float64), axis=1)
    rxy, qxy = pair.reference.gt_xyyaw[:, :2], pair.query.gt_xyyaw[:, :2]
    t = np.argmin(((qxy[:, None] - rxy[None]) ** 2).sum(-1), axis=1)
    err = np.linalg.norm(rxy[t] - rxy[m], axis=1)
    return err <= pair.tolerance_m, err


@pytest.fixture(scope="module")
def full_pairs() -> dict[str, TraversePair]:
    """One full-length normal pair per preset (a few seconds in all)."""
    return {p: make_pair(p, "normal", seed=0) for p in PRESETS}


@pytest.fixture(scope="module")
def short_pairs() -> dict[str, TraversePair]:
    """A 40 m office loop under both conditions, same seed (same world and reference)."""
    return {c: make_pair("office", c, seed=0, length_m=40.0) for c in CONDITIONS}


def _arrays(pair: TraversePair) -> list[np.ndarray]:
    return [a for t in (pair.reference, pair.query) for a in (t.times_s, t.odom_xyyaw, t.gt_xyyaw, t.images)]


@pytest.mark.parametrize("preset", ["campus", "corridor"])
def test_deterministic_for_a_seed(preset: str) -> None:
    a = make_pair(preset, "adverse", seed=5, length_m=20.0)
    b = make_pair(preset, "adverse", seed=5, length_m=20.0)
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.query.metadata == b.query.metadata
    c = make_pair(preset, "adverse", seed=6, length_m=20.0)
    assert not np.array_equal(a.reference.gt_xyyaw[:50], c.reference.gt_xyyaw[:50])
    assert not np.array_equal(a.query.images[:50], c.query.images[:50])


def test_reference_shared_between_conditions(short_pairs) -> None:
    n, a = short_pairs["normal"], short_pairs["adverse"]
    np.testing.assert_array_equal(n.reference.images, a.reference.images)
    np.testing.assert_array_equal(n.reference.gt_xyyaw, a.reference.gt_xyyaw)
    assert not np.array_equal(n.query.gt_xyyaw[:20], a.query.gt_xyyaw[:20])


@pytest.mark.parametrize("preset", PRESETS)
def test_route_lengths_speeds_and_rate(full_pairs, preset: str) -> None:
    spec = preset_spec(preset)
    pair = full_pairs[preset]
    route = make_route(preset, seed=0)
    loop = np.vstack([route.xy, route.xy[:1]])
    assert path_length_m(loop)[-1] == pytest.approx(spec.length_m, rel=0.01)
    lengths = {"office": 70, "office-train": 60, "campus": 160, "campus-train": 210, "corridor": 120}
    assert {**lengths, "corridor-train": 110}[preset] == spec.length_m
    assert pair.tolerance_m == (0.5 if spec.kind == "office" else 1.0)
    for tr in (pair.reference, pair.query):
        assert isinstance(tr, Traverse) and tr.gt_xyyaw is not None and tr.images is not None
        assert tr.images.shape[1:] == (32, 64) and tr.images.dtype == np.uint8
        dt = np.diff(tr.times_s)
        assert np.all(np.abs(dt - 0.1) < 0.005)  # 10 Hz
        speed = np.linalg.norm(np.diff(tr.gt_xyyaw[:, :2], axis=0), axis=1) / dt
        # Speed profile clipped to 0.3-0.7 m/s; stamp jitter (±2 ms) and swerving widen the measured range a bit.
        assert 0.45 < np.mean(speed) < 0.55 and speed.min() > 0.25 and speed.max() < 0.8
        assert 0.93 * spec.length_m < tr.gt_arclength_m[-1] < 1.03 * spec.length_m
        json.dumps(tr.metadata)  # serialisable: Traverse.save and bags keep it
    # The query retraces the route: small lateral deviation from the reference path.
    rxy, qxy = pair.reference.gt_xyyaw[:, :2], pair.query.gt_xyyaw[::5, :2]
    cross = np.sqrt(((qxy[:, None] - rxy[None]) ** 2).sum(-1).min(axis=1))
    assert np.percentile(cross, 99) < (0.4 if spec.kind == "office" else 0.8)
    assert np.median(cross) > 0.005  # but not a copy of it


def test_presets_are_different_worlds(full_pairs) -> None:
    office, train = full_pairs["office"], full_pairs["office-train"]
    assert not np.allclose(make_route("office").xy[:100], make_route("office-train").xy[:100])
    d = get_descriptor("sad")
    # Appearance differs too: the training world's places do not match the test world's closely.
    a, b = d.compute(office.reference.images[::20]), d.compute(train.reference.images[::20])
    cross = np.sqrt(np.maximum(2 - 2 * a @ b.T, 0)).min(axis=1)
    own = np.linalg.norm(a - d.compute(office.query.images[::20][: len(a)]), axis=1)
    assert np.median(cross) > 0.9 and np.median(cross) > np.median(own) - 0.3


def test_wheel_odometry_error_statistics(full_pairs) -> None:
    for pair in full_pairs.values():
        for tr in (pair.reference, pair.query):
            err = tr.metadata["odometry_error"]
            assert 0.01 <= abs(err["scale_error"]) <= 0.02
            assert 0.1 <= abs(err["heading_drift_deg_per_m"]) <= 0.4
            np.testing.assert_allclose(tr.odom_xyyaw[0], 0.0)  # odometry frame starts at the first pose
            ratio = tr.odometer_m[-1] / tr.gt_arclength_m[-1] - 1
            assert 0.008 < abs(ratio) < 0.022 and np.sign(ratio) == np.sign(err["scale_error"])
            # Accumulated heading error = drift per metre x distance + turn-rate scale error x total turn, up to
            # the heading random walk (~2 deg over 200 m); never zero.
            d_true = np.unwrap(tr.gt_xyyaw[:, 2]) - tr.gt_xyyaw[0, 2]
            d_odom = np.unwrap(tr.odom_xyyaw[:, 2])
            drift_deg = np.rad2deg(d_odom[-1] - d_true[-1])
            expected_deg = err["heading_drift_deg_per_m"] * tr.gt_arclength_m[-1] + np.rad2deg(
                err["yaw_scale_error"] * d_true[-1]
            )
            assert abs(drift_deg - expected_deg) < 4.0
            assert abs(drift_deg) > 1.0


def test_odometry_integration_is_exact_without_errors(full_pairs) -> None:
    gt = full_pairs["campus"].query.gt_xyyaw
    odom, _ = simulate_wheel_odometry(
        gt,
        np.random.default_rng(0),
        scale_error=0.0,
        yaw_scale_error=0.0,
        heading_drift_rad_per_m=0.0,
        step_noise=0.0,
        yaw_noise_rad_per_sqrt_m=0.0,
    )
    # The odometry frame is the map frame moved to the first pose.
    c, s = np.cos(gt[0, 2]), np.sin(gt[0, 2])
    rel = gt[:, :2] - gt[0, :2]
    expected = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])
    np.testing.assert_allclose(odom[:, :2], expected, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (odom[:, 2] - (gt[:, 2] - gt[0, 2])))), 0.0, atol=1e-9)


def test_the_package_keeps_the_module_s_public_names() -> None:
    """``vprfuse.datasets.synthetic`` was one module: its callers import these names from the package unchanged."""
    import vprfuse.datasets.synthetic as synthetic

    names = {"PRESETS", "CONDITIONS", "PresetSpec", "Route", "TraversePair", "preset_spec", "make_route"}
    names |= {"make_pair", "dead_reckon", "simulate_wheel_odometry", "write_world"}
    assert set(synthetic.__all__) == names
    for name in names:
        assert name.isupper() or getattr(synthetic, name).__module__.startswith("vprfuse.datasets.synthetic.")


def test_dead_reckoning_composes_the_steps_as_gtsam_does() -> None:
    """The one integration of wheel odometry (the synthetic worlds' and ``simulate_log``'s): GTSAM ``Pose2``s."""
    import gtsam

    rng = np.random.default_rng(5)
    steps = np.column_stack([rng.uniform(0.0, 0.3, 400), rng.normal(0.0, 0.02, 400), rng.normal(0.0, 0.2, 400)])
    origin = (5.0, -3.0, 3.0)
    got = dead_reckon(steps, origin)
    pose = gtsam.Pose2(*origin)
    expected = [[pose.x(), pose.y(), pose.theta()]]
    for dx, dy, dyaw in steps:
        pose = pose.compose(gtsam.Pose2(dx, dy, dyaw))
        expected.append([pose.x(), pose.y(), pose.theta()])
    expected = np.asarray(expected)
    assert got.shape == (401, 3)
    np.testing.assert_allclose(got[:, :2], expected[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[:, 2] - expected[:, 2]))), 0.0, atol=1e-9)
    assert np.all((got[:, 2] >= -np.pi) & (got[:, 2] < np.pi))
    np.testing.assert_array_equal(dead_reckon(np.zeros((0, 3)), origin), [[5.0, -3.0, 3.0]])


def test_adverse_has_lower_in_tolerance_rate_and_gross_failures(short_pairs) -> None:
    rates = {}
    for c, pair in short_pairs.items():
        for name in ("sad", "hog"):
            ok, err = _in_tolerance(pair, name)
            rates[c, name] = ok.mean()
            if c == "adverse":
                # Failures are gross (aliasing, occlusion), not near misses just outside tolerance.
                assert np.mean(err[~ok] > 5 * pair.tolerance_m) > 0.7
    for name in ("sad", "hog"):
        assert rates["normal", name] > 0.8
        assert rates["adverse", name] < rates["normal", name] - 0.1
    assert short_pairs["adverse"].query.metadata["events"]  # glare/occlusion/... bursts were applied


def test_aliased_segments_cause_gross_normal_failures(full_pairs) -> None:
    pair = full_pairs["office"]
    ok, err = _in_tolerance(pair, "sad")
    assert 0.8 < ok.mean() < 0.99
    assert np.mean(err[~ok] > 5.0) > 0.8  # failures land on the far copy (>= 10 m away)
    assert pair.reference.metadata["alias_segments_m"]


@pytest.fixture(scope="module")
def corridor() -> dict[str, TraversePair]:
    """The hard world at full length, both conditions of seed 0 (the demo's seed)."""
    return {c: make_pair("corridor", c, seed=0) for c in CONDITIONS}


def _route_arc(preset: str, seed: int, xy: np.ndarray) -> np.ndarray:
    """Arc length (m) of the route sample nearest to each position."""
    route = make_route(preset, seed)
    near = np.argmin(((xy[:, None] - route.xy[None, ::5]) ** 2).sum(-1), axis=1) * 5
    return route.s_m[near]


def test_corridor_is_a_hard_world_with_consistent_aliasing(corridor) -> None:
    spec = preset_spec("corridor")
    ok_adverse, _ = _in_tolerance(corridor["adverse"], "hog")
    assert 0.30 <= ok_adverse.mean() <= 0.45  # the demo's descriptor; other seeds spread wider (docs/hard_world.md)
    pair = corridor["normal"]
    ok, _ = _in_tolerance(pair, "hog")
    # Copied stretches: the route starts inside one, and together they cover about two thirds of the loop.
    length = spec.length_m
    segments = pair.reference.metadata["alias_segments_m"]
    covered = sum(2 * seg for _, _, seg in segments) / length
    assert 0.5 < covered <= 0.7 and min(seg for *_, seg in segments) >= 15.0
    assert any(
        (0.0 - a) % length < seg for pair_ in segments for a, seg in ((pair_[0], pair_[2]), (pair_[1], pair_[2]))
    )
    # Under the normal condition every wrong match lies on the copy of the true place, and consecutive wrong
    # matches agree: the matched place advances with the query, as a right match would.
    d = get_descriptor("hog")
    q, r = d.compute(pair.query.images), d.compute(pair.reference.images)
    m = np.argmin(2.0 - 2.0 * q.astype(np.float64) @ r.T.astype(np.float64), axis=1)
    s_true = _route_arc("corridor", 0, pair.query.gt_xyyaw[:, :2])
    s_match = _route_arc("corridor", 0, pair.reference.gt_xyyaw[m, :2])
    copy = np.full(len(m), np.nan)
    for a, b, seg in segments:
        for src, dst in ((a, b), (b, a)):
            inside = (s_true - src) % length < seg
            copy[inside] = (s_true[inside] - src + dst) % length

    def circ(x: np.ndarray) -> np.ndarray:
        return np.abs((x + length / 2) % length - length / 2)

    wrong = ~ok
    assert 0.3 < wrong[np.isfinite(copy)].mean() < 0.7 and wrong[~np.isfinite(copy)].mean() < 0.02
    on_copy = wrong & (circ(s_match - copy) < 2.0)
    assert on_copy.sum() > 0.95 * wrong.sum()
    both = on_copy[1:] & on_copy[:-1]
    advance = circ(np.diff(s_match)) - circ(np.diff(s_true))
    assert both.sum() > 200 and np.mean(np.abs(advance[both]) < 0.5) > 0.95


def test_bad_arguments() -> None:
    with pytest.raises(VprfuseError, match="preset"):
        make_pair("kitchen")
    with pytest.raises(VprfuseError, match="condition"):
        make_pair("office", "foggy")
    with pytest.raises(VprfuseError, match="seed"):
        make_pair("office", seed=-1)
    with pytest.raises(VprfuseError, match="length_m"):
        make_pair("office", length_m=3.0)
    with pytest.raises(VprfuseError, match="gt_xyyaw"):
        simulate_wheel_odometry(np.zeros((4, 2)), np.random.default_rng(0))
    with pytest.raises(VprfuseError, match="format"):
        write_world("/nonexistent-never-written", format="ros3")


def test_descriptor_option_fills_traverses() -> None:
    pair = make_pair("office", "normal", seed=1, length_m=10.0, descriptor="hog")
    assert pair.reference.descriptors.shape == (len(pair.reference), 756)
    assert pair.query.metadata["descriptor"] == "hog"


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_write_world_round_trip(tmp_path, fmt: str) -> None:
    from vprfuse.datasets.bags import read_traverse

    paths = write_world(tmp_path, format=fmt, seed=4, presets=["office"], conditions=["adverse"], length_m=10.0)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [p.name for p in paths] == [manifest["pairs"][0]["reference"], manifest["pairs"][0]["query"]]
    assert manifest["pairs"][0]["tolerance_m"] == 0.5 and manifest["seed"] == 4
    pair = make_pair("office", "adverse", seed=4, length_m=10.0)
    for path, expected in zip(paths, (pair.reference, pair.query), strict=True):
        assert path.exists()
        t = manifest["topics"]
        back = read_traverse(path, t["image"], t["odom"], gt_topic=t["gt"], rate_hz=None)
        assert len(back) == len(expected)
        np.testing.assert_array_equal(back.images, expected.images)
        np.testing.assert_allclose(back.odom_xyyaw, expected.odom_xyyaw, atol=1e-6)
        np.testing.assert_allclose(back.gt_xyyaw, expected.gt_xyyaw, atol=1e-6)
        np.testing.assert_allclose(back.times_s, expected.times_s, atol=1e-6)
