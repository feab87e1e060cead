"""Loaders for the public data: Nordland as a semi-real traverse pair, and the SPEDTest scores."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from vprfuse.datasets.public import DATA_ENV, load_nordland_pair, load_spedtest, nordland_places, spedtest_techniques
from vprfuse.errors import VprfuseError


def _fake_nordland(root: Path, names: dict[str, list[str]], size=(32, 64)) -> None:
    rng = np.random.default_rng(0)
    for season, files in names.items():
        (root / "nordland" / season).mkdir(parents=True)
        for f in files:
            img = rng.integers(0, 256, size=(*size, 3), dtype=np.uint8)  # stored as RGB, like the real data
            assert cv2.imwrite(str(root / "nordland" / season / f), img)


def test_nordland_pair_from_a_small_folder(tmp_path: Path) -> None:
    names = [f"images-{i:05d}.png" for i in range(0, 80, 10)]
    _fake_nordland(tmp_path, {"summer": names + ["images-99999.png"], "winter": names})
    pair = load_nordland_pair(root=tmp_path, spacing_m=2.0)
    assert pair.preset == "nordland" and pair.condition == "summer-winter"
    assert pair.tolerance_m == pytest.approx(3.0)  # ±1 frame
    ref, qry = pair.reference, pair.query
    assert len(ref) == len(qry) == len(names)  # only names present in both seasons
    assert ref.metadata["places"] == names
    np.testing.assert_allclose(ref.gt_xyyaw[:, 0], np.arange(len(names)) * 2.0)
    np.testing.assert_array_equal(ref.gt_xyyaw, qry.gt_xyyaw)  # same file name = same place
    grey = cv2.imread(str(tmp_path / "nordland" / "winter" / names[3]), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(qry.images[3], grey)
    assert qry.images.shape == (len(names), 32, 64) and qry.images.dtype == np.uint8
    assert np.allclose(np.diff(ref.times_s), 0.1) and np.all(np.diff(qry.times_s) > 0)
    # Wheel odometry with errors, different for the two traverses, starting at the origin.
    np.testing.assert_allclose(ref.odom_xyyaw[0], 0.0)
    assert not np.allclose(ref.odom_xyyaw, qry.odom_xyyaw)
    k = ref.metadata["odometry_error"]["scale_error"]
    assert 0.01 <= abs(k) <= 0.02
    assert abs(ref.odometer_m[-1] / ref.gt_arclength_m[-1] - 1 - k) < 0.02  # 8 steps of 2 % noise
    # ±1 frame is in tolerance with the spec's reference-to-reference rule; 2 frames is not.
    xy = ref.gt_xyyaw[:, :2]
    assert np.linalg.norm(xy[4] - xy[5]) <= pair.tolerance_m < np.linalg.norm(xy[4] - xy[6])
    sub = load_nordland_pair(root=tmp_path, n_places=3, start=2)
    assert sub.reference.metadata["places"] == names[2:5]


def test_nordland_missing_data_says_where(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(VprfuseError, match=f"{tmp_path}.*nordland.*{DATA_ENV}"):
        load_nordland_pair(root=tmp_path)
    monkeypatch.setenv(DATA_ENV, str(tmp_path / "elsewhere"))
    with pytest.raises(VprfuseError, match="elsewhere"):
        load_nordland_pair()
    _fake_nordland(tmp_path, {"summer": ["a.png", "b.png"]})
    with pytest.raises(VprfuseError, match="winter"):
        load_nordland_pair(root=tmp_path)


def test_nordland_bad_arguments(tmp_path: Path) -> None:
    _fake_nordland(tmp_path, {"summer": ["a.png", "b.png", "c.png"], "winter": ["a.png", "b.png", "c.png"]})
    with pytest.raises(VprfuseError, match="spacing_m"):
        load_nordland_pair(root=tmp_path, spacing_m=0.0)
    with pytest.raises(VprfuseError, match="n_places"):
        load_nordland_pair(root=tmp_path, n_places=5)
    with pytest.raises(VprfuseError, match="start"):
        load_nordland_pair(root=tmp_path, start=3)
    (tmp_path / "nordland" / "winter" / "b.png").write_bytes(b"not a png")
    with pytest.raises(VprfuseError, match="b.png.*decode"):
        load_nordland_pair(root=tmp_path)


def test_nordland_real_data(shared_data: Path) -> None:
    if not (shared_data / "nordland").exists():
        pytest.skip(f"Nordland images not found under {shared_data}")
    assert len(nordland_places()) == 3576
    pair = load_nordland_pair(n_places=300, start=1000)
    assert pair.query.images.shape == (300, 32, 64)
    from vprfuse.datasets.descriptors import get_descriptor

    # Summer-to-winter is hard but far better than chance (±1 frame of 300 is 1 %) for HOG.
    d = get_descriptor("hog")
    q, r = d.compute(pair.query.images), d.compute(pair.reference.images)
    m = np.argmin(2 - 2 * q @ r.T, axis=1)
    assert np.mean(np.abs(m - np.arange(300)) <= 1) > 0.1


def test_spedtest_scores(shared_data: Path) -> None:
    techniques = spedtest_techniques()
    if not techniques:
        pytest.skip("no SPEDTest scores in the shared data")
    s = load_spedtest(techniques[0])
    assert s.distances.shape == s.correct.shape == (607, 607)
    assert s.distances.min() == pytest.approx(0.0) and s.distances.max() == pytest.approx(1.0)
    assert s.labels.shape == (607,) and set(np.unique(s.labels)) <= {0, 1}
    with pytest.raises(VprfuseError, match="technique 'nope'"):
        load_spedtest("nope")
