"""Angle wrapping has one definition, :func:`vprfuse.angles.wrap_angle`, that every layer uses."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from vprfuse.angles import wrap_angle
from vprfuse.fusion.core import se2


def test_the_fusion_core_reexports_the_one_definition() -> None:
    assert se2.wrap_angle is wrap_angle


def test_range_and_agreement_with_gtsam() -> None:
    a = np.random.default_rng(0).uniform(-40.0, 40.0, 2000)
    w = wrap_angle(a)
    assert w.dtype == np.float64 and w.shape == a.shape
    assert np.all((w >= -math.pi) & (w < math.pi))
    theta = np.array([gtsam.Rot2.fromAngle(x).theta() for x in a])  # GTSAM's own normalisation, (-pi, pi]
    np.testing.assert_allclose(np.cos(w - theta), 1.0, atol=1e-12)
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(-math.pi) == -math.pi


def test_scalars_stay_scalars_and_keep_the_filters_arithmetic() -> None:
    """The filters' per-frame wraps were ``(x + pi) % 2pi - pi`` on floats: the same bits for every input."""
    rng = np.random.default_rng(1)
    values = np.concatenate([rng.uniform(-10.0, 10.0, 500), [0.0, -0.0, math.pi, -math.pi, 3 * math.pi, 1e-300]])
    for x in values:
        for arg in (float(x), np.float64(x), np.array(x)):
            got = wrap_angle(arg)
            assert type(got) is float
            assert got == (float(x) + math.pi) % (2.0 * math.pi) - math.pi
    np.testing.assert_array_equal(
        wrap_angle(values), [(float(x) + math.pi) % (2.0 * math.pi) - math.pi for x in values]
    )
    assert isinstance(wrap_angle(3), float) and wrap_angle(np.arange(3)).dtype == np.float64
