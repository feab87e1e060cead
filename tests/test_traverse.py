import numpy as np
import pytest

from vprfuse.datasets.traverse import Traverse, path_length_m
from vprfuse.errors import DataError, VprfuseError


def _traverse(n=20, with_images=True):
    rng = np.random.default_rng(0)
    t = np.arange(n) * 0.1
    odom = np.c_[np.arange(n) * 0.05, np.zeros(n), np.zeros(n)]
    gt = odom + rng.normal(0, 0.01, odom.shape)
    desc = rng.normal(size=(n, 8)).astype(np.float32)
    ims = rng.integers(0, 255, (n, 4, 6, 3), dtype=np.uint8) if with_images else None
    return Traverse(t, odom, gt, desc, ims, {"descriptor": "test", "rate_hz": 10.0})


def test_save_load_round_trip(tmp_path):
    tr = _traverse()
    p = tr.save(tmp_path / "a.npz")
    back = Traverse.load(p)
    for name in ("times_s", "odom_xyyaw", "gt_xyyaw", "descriptors", "images"):
        np.testing.assert_array_equal(getattr(tr, name), getattr(back, name))
    assert back.metadata["descriptor"] == "test"
    assert back.descriptors.dtype == np.float32
    assert not list(tmp_path.glob("*.tmp"))


def test_odometer_is_cumulative_path_length():
    tr = _traverse()
    np.testing.assert_allclose(tr.odometer_m, np.arange(20) * 0.05)
    np.testing.assert_allclose(path_length_m(np.array([[0, 0], [3, 4], [3, 5]])), [0, 5, 6])


def test_unsorted_stamps_rejected():
    with pytest.raises(VprfuseError, match="times_s.*strictly increasing"):
        Traverse(np.array([0.0, 0.2, 0.1]), np.zeros((3, 3)))


def test_nan_odometry_rejected_with_row():
    odom = np.zeros((3, 3))
    odom[1, 0] = np.nan
    with pytest.raises(VprfuseError, match="odom_xyyaw.*rows 1"):
        Traverse(np.arange(3.0), odom)


def test_missing_fields_and_missing_file(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, times_s=np.arange(3.0))
    with pytest.raises(VprfuseError, match="missing field"):
        Traverse.load(bad)
    with pytest.raises(VprfuseError, match="not found"):
        Traverse.load(tmp_path / "nope.npz")
    trunc = tmp_path / "trunc.npz"
    _traverse().save(trunc)
    trunc.write_bytes(trunc.read_bytes()[:100])
    with pytest.raises(VprfuseError, match="cannot read"):
        Traverse.load(trunc)
    whole = _traverse().save(tmp_path / "whole.npz")
    fields = dict(np.load(whole))
    fields["metadata_json"] = np.array('["a", "list"]')
    np.savez(tmp_path / "listmeta.npz", **fields)
    with pytest.raises(DataError, match="listmeta.npz: field 'metadata_json' must hold a JSON object"):
        Traverse.load(tmp_path / "listmeta.npz")
    png = tmp_path / "image.npz"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(DataError, match="image.npz: cannot read traverse file"):
        Traverse.load(png)


def _covariances(n: int) -> np.ndarray:
    c = np.zeros((n, 3, 3))
    c[:, [0, 1, 2], [0, 1, 2]] = 1e-3 * (1 + np.arange(n))[:, None]
    c[:, 0, 1] = c[:, 1, 0] = 2e-4
    return c


def test_odometry_covariance_round_trips_and_is_sliced(tmp_path):
    tr = _traverse()
    tr.odom_covariance = _covariances(len(tr))
    tr.validate()
    back = Traverse.load(tr.save(tmp_path / "c.npz"))
    np.testing.assert_array_equal(back.odom_covariance, tr.odom_covariance)
    np.testing.assert_array_equal(back.subset(np.arange(3, 9)).odom_covariance, tr.odom_covariance[3:9])
    assert Traverse.load(_traverse().save(tmp_path / "n.npz")).odom_covariance is None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda c: c[:, :2], r"must have shape \(20, 3, 3\)"),
        (lambda c: np.where(np.arange(20)[:, None, None] == 4, np.nan, c), "NaN or infinite values at rows 4"),
        (lambda c: c + np.where(np.arange(20)[:, None, None] == 6, np.triu(np.ones((3, 3)), 1), 0), "not symmetric"),
        (
            lambda c: c - np.where(np.arange(20)[:, None, None] == 9, np.eye(3), 0),
            "not positive semi-definite at rows 9",
        ),
    ],
)
def test_a_bad_odometry_covariance_names_the_field(change, message):
    tr = _traverse()
    with pytest.raises(DataError, match=f"field 'odom_covariance'.*{message}"):
        Traverse(tr.times_s, tr.odom_xyyaw, odom_covariance=change(_covariances(len(tr))))
