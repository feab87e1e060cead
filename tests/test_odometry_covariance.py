"""The odometry covariance a bag carries reaches the localizers: bag -> Traverse -> npz -> observations -> noise."""

from __future__ import annotations

import numpy as np
import pytest

from vprfuse.datasets import bags
from vprfuse.datasets.synthetic import make_pair
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import DataError
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.core.observe import observe


def _growing_covariance(tr: Traverse) -> np.ndarray:
    """A drifting odometry's pose covariance: variances growing with distance, an x-yaw correlation."""
    s = tr.odometer_m
    cov = np.zeros((len(tr), 3, 3))
    cov[:, 0, 0] = 1e-4 + 4e-4 * s
    cov[:, 1, 1] = 1e-4 + 1e-4 * s
    cov[:, 2, 2] = 1e-5 + 1e-4 * s
    cov[:, 0, 2] = cov[:, 2, 0] = 0.5 * np.sqrt(cov[:, 0, 0] * cov[:, 2, 2])
    return cov


@pytest.fixture(scope="module")
def pair():
    p = make_pair("office", "normal", seed=3, length_m=20.0, descriptor="sad")
    p.query.odom_covariance = _growing_covariance(p.query)
    p.query.validate()
    return p


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_covariance_survives_a_real_bag_and_reaches_the_localizers(tmp_path, pair, fmt):
    q = pair.query
    path = bags.write_bag(q, tmp_path / ("q.bag" if fmt == "ros1" else "q"), format=fmt)
    cov36 = next(iter(bags.iter_messages(path, ["/odom"]))).msg.pose.covariance
    assert cov36[0] == q.odom_covariance[0, 0, 0] and cov36[5] == q.odom_covariance[0, 0, 2]  # in the 6x6 slots

    back = bags.read_traverse(path, "/camera/image_raw", "/odom", gt_topic="/ground_truth/odom", descriptor="sad")
    assert len(back) == len(q)
    np.testing.assert_array_equal(back.odom_covariance, q.odom_covariance)

    saved = Traverse.load(back.save(tmp_path / "q.npz"))
    np.testing.assert_array_equal(saved.odom_covariance, q.odom_covariance)
    np.testing.assert_array_equal(saved.subset(slice(5, 50)).odom_covariance, q.odom_covariance[5:50])

    obs = observe(pair.reference, saved, {"monitor": None}, pair.tolerance_m)
    np.testing.assert_array_equal(obs.odom_covariance, q.odom_covariance)
    assert localize(obs, "ungated").info["odom_noise"] == "covariance:cumulative"
    assert localize(obs, "ekf-ungated").info["odom_noise"] == "covariance:cumulative"
    # without it the model is used: the covariance is what changed the noise
    plain = observe(pair.reference, saved.subset(slice(None)), {"monitor": None}, pair.tolerance_m)
    plain.odom_covariance = None
    assert localize(plain, "ungated").info["odom_noise"] == "model"


def test_zero_covariance_and_types_without_one_give_none(tmp_path, pair):
    q = pair.reference  # no covariance: write_bag writes zeros
    path = bags.write_bag(q, tmp_path / "r.bag")
    assert bags.read_traverse(path, "/camera/image_raw", "/odom").odom_covariance is None
    withcov = bags.write_bag(pair.query, tmp_path / "q.bag")
    assert bags.read_traverse(withcov, "/camera/image_raw", "/odom", read_covariance=False).odom_covariance is None


def test_a_bag_covariance_that_is_not_a_covariance_is_refused_naming_the_message(tmp_path, pair):
    q = pair.query.subset(slice(0, 20))
    bad = q.odom_covariance.copy()
    bad[7, 0, 0] = -1.0  # "unknown" in some drivers' convention; not a variance
    with pytest.raises(DataError, match="odom_covariance"):
        Traverse(q.times_s, q.odom_xyyaw, odom_covariance=bad)
    # a driver that publishes it anyway
    with bags.open_writer(tmp_path / "b.bag", "ros1") as w:
        cam, odom = w.add_topic("/cam", bags.IMAGE), w.add_topic("/odom", bags.ODOMETRY)
        for i, ns in enumerate(bags.seconds_to_ns(q.times_s).tolist()):
            w.write(cam, ns, w.build.image(i, ns, q.images[i]))
            w.write(odom, ns, w.build.odometry(i, ns, "odom", q.odom_xyyaw[i], bad[i]))
    with pytest.raises(DataError, match=r"'/odom' message 7 field 'pose.covariance'.*not positive semi-definite"):
        bags.read_traverse(tmp_path / "b.bag", "/cam", "/odom")
    assert bags.read_traverse(tmp_path / "b.bag", "/cam", "/odom", read_covariance=False).odom_covariance is None
