"""Image descriptors: shapes, normalisation, batching, the SAD/SSD relation, the registry and the torch plug-in."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from vprfuse.datasets.descriptors import (
    HOGDescriptor,
    ImageDescriptor,
    SADDescriptor,
    TorchDescriptor,
    available_descriptors,
    get_descriptor,
    register_descriptor,
)
from vprfuse.datasets.synthetic import make_pair
from vprfuse.errors import VprfuseError


@pytest.fixture(scope="module")
def pair():
    """A short synthetic office pair (20 m loop): real rendered images, fast."""
    return make_pair("office", "normal", seed=3, length_m=20.0)


@pytest.fixture(scope="module")
def random_images() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(7, 32, 64), dtype=np.uint8)


@pytest.mark.parametrize("name,dim", [("sad", 64 * 32), ("hog", 756)])
@pytest.mark.parametrize("colour", [False, True])
def test_shape_dtype_norm_and_batching(name: str, dim: int, colour: bool, random_images: np.ndarray) -> None:
    images = np.repeat(random_images[..., None], 3, axis=-1) if colour else random_images
    desc = get_descriptor(name, batch_size=3)
    out = desc.compute(images)
    assert desc.dim == dim
    assert out.shape == (len(images), dim) and out.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)
    one_by_one = np.concatenate([desc.compute(images[i : i + 1]) for i in range(len(images))])
    np.testing.assert_allclose(out, one_by_one, rtol=0, atol=1e-6)
    big_batch = get_descriptor(name, batch_size=100).compute(images)
    np.testing.assert_array_equal(out, big_batch)


def test_bgr_equals_grey_conversion(random_images: np.ndarray) -> None:
    rng = np.random.default_rng(1)
    bgr = rng.integers(0, 256, size=(4, 32, 64, 3), dtype=np.uint8)
    grey = np.stack([cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in bgr])
    for name in ("sad", "hog"):
        d = get_descriptor(name)
        # OpenCV rounds its fixed-point conversion differently by at most one grey level.
        assert np.max(np.abs(d.compute(bgr) - d.compute(grey))) < 0.05


def test_sad_is_patch_normalised_thumbnail(random_images: np.ndarray) -> None:
    d = SADDescriptor(width=32, height=16, patch=4)
    thumbs = d.thumbnails(random_images)
    blocks = thumbs.reshape(len(random_images), 4, 4, 8, 4)
    np.testing.assert_allclose(blocks.mean(axis=(2, 4)), 0.0, atol=1e-5)
    np.testing.assert_allclose(blocks.std(axis=(2, 4)), 1.0, atol=1e-4)
    # A flat image has no information: all zeros, never NaN.
    flat = d.compute(np.full((1, 32, 64), 128, dtype=np.uint8))
    assert np.all(flat == 0)


def test_sad_euclidean_is_monotone_in_ssd_and_ranks_like_sad(pair) -> None:
    d = get_descriptor("sad")
    q_img, r_img = pair.query.images[::7], pair.reference.images[::3]
    q, r = d.compute(q_img), d.compute(r_img)
    tq, tr = d.thumbnails(q_img).reshape(len(q), -1), d.thumbnails(r_img).reshape(len(r), -1)
    n_pix = tq.shape[1]
    ssd = ((tq[:, None, :].astype(np.float64) - tr[None, :, :]) ** 2).sum(-1)
    euclid = np.linalg.norm(q[:, None, :].astype(np.float64) - r[None, :, :], axis=-1)
    # Every block has contrast, so the raw norm is sqrt(n_pix) and distance = sqrt(SSD / n_pix) exactly.
    np.testing.assert_allclose(euclid, np.sqrt(ssd / n_pix), rtol=1e-4, atol=1e-5)
    # SeqSLAM's SAD ranks references almost the same way (not exactly: L1 vs L2).
    sad = np.abs(tq[:, None, :] - tr[None, :, :]).sum(-1)
    assert np.mean(np.argmin(sad, axis=1) == np.argmin(euclid, axis=1)) >= 0.8
    rank_corr = [
        np.corrcoef(np.argsort(np.argsort(a)), np.argsort(np.argsort(b)))[0, 1]
        for a, b in zip(sad, euclid, strict=True)
    ]
    assert np.median(rank_corr) > 0.9


def test_hog_equals_opencv(random_images: np.ndarray) -> None:
    h = HOGDescriptor()
    ref = cv2.HOGDescriptor((64, 32), (16, 16), (8, 8), (8, 8), 9).compute(random_images[0]).reshape(-1)
    np.testing.assert_allclose(h.compute(random_images[:1])[0], ref / np.linalg.norm(ref), atol=1e-6)
    # Other sizes are resized to the window.
    assert h.compute(np.zeros((2, 48, 80), dtype=np.uint8) + 9).shape == (2, 756)


@pytest.mark.parametrize("name", ["sad", "hog"])
def test_neighbouring_places_closer_than_distant(pair, name: str) -> None:
    ref = pair.reference
    desc = get_descriptor(name).compute(ref.images)
    s = ref.gt_arclength_m
    idx = np.arange(0, len(ref) - 4, 5)
    near = np.linalg.norm(desc[idx] - desc[idx + 1], axis=1)  # next frame, ~0.05 m on
    mid = np.linalg.norm(desc[idx] - desc[idx + 4], axis=1)  # ~0.2 m on
    far_j = (idx + len(ref) // 2) % len(ref)  # half a loop (~10 m) away
    assert np.all(np.abs(s[far_j] - s[idx]) > 5.0)
    far = np.linalg.norm(desc[idx] - desc[far_j], axis=1)
    assert np.mean(near < far) >= 0.95
    # Distance grows with separation: a smooth appearance field, not random images.
    assert np.median(near) < np.median(mid) < np.median(far)
    assert np.median(near) < 0.7 * np.median(far)


def test_bad_images_raise() -> None:
    d = get_descriptor("sad")
    with pytest.raises(VprfuseError, match="uint8"):
        d.compute(np.zeros((2, 32, 64), dtype=np.float32))
    with pytest.raises(VprfuseError, match="shape"):
        d.compute(np.zeros((2, 32, 64, 4), dtype=np.uint8))
    with pytest.raises(VprfuseError, match="shape"):
        d.compute(np.zeros((64,), dtype=np.uint8))


def test_registry() -> None:
    assert {"sad", "hog"} <= set(available_descriptors())
    assert isinstance(get_descriptor("hog", width=32, height=16, block=8, stride=4, cell=4), HOGDescriptor)
    with pytest.raises(VprfuseError, match="unknown descriptor 'nope'.*hog"):
        get_descriptor("nope")
    with pytest.raises(VprfuseError, match="bad arguments"):
        get_descriptor("sad", colour=True)
    with pytest.raises(VprfuseError, match="multiple of patch"):
        get_descriptor("sad", width=30, patch=8)
    with pytest.raises(VprfuseError, match="stride"):
        get_descriptor("hog", width=60)
    with pytest.raises(VprfuseError, match="already registered"):
        register_descriptor("sad", SADDescriptor)
    register_descriptor("sad-small", lambda **kw: SADDescriptor(width=16, height=8, patch=4, **kw))
    assert get_descriptor("sad-small").dim == 128
    with pytest.raises(TypeError, match="callable"):  # a programming error, not a user's
        register_descriptor("x", 3)


class _TinyNet(torch.nn.Module):
    """A randomly initialised conv net standing in for a learned descriptor; records how it was run."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(1, 4, kernel_size=3, stride=2)
        self.drop = torch.nn.Dropout(0.5)
        self.pool = torch.nn.AdaptiveAvgPool2d((2, 4))
        self.calls: list[tuple[bool, bool]] = []

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.calls.append((self.training, torch.is_grad_enabled()))
        return self.pool(self.drop(torch.relu(self.conv(x))))  # [n, 4, 2, 4] -> flattened to 32


def test_torch_plugin(random_images: np.ndarray) -> None:
    torch.manual_seed(0)
    net = _TinyNet()
    net.train()
    desc = TorchDescriptor(net, name="tiny", batch_size=3)
    assert desc.dim is None
    out = desc.compute(random_images)
    assert out.shape == (len(random_images), 32) and out.dtype == np.float32 and desc.dim == 32
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)
    # Eval mode (dropout off) and no gradients on every call; the caller's mode is restored.
    assert net.calls and all(not training and not grad for training, grad in net.calls)
    assert net.training
    np.testing.assert_allclose(desc.compute(random_images), out, atol=1e-6)  # deterministic: dropout is off
    one = np.concatenate([desc.compute(random_images[i : i + 1]) for i in range(len(random_images))])
    np.testing.assert_allclose(one, out, atol=1e-5)
    # Matches running the module by hand.
    with torch.no_grad():
        net.eval()
        by_hand = net(torch.from_numpy(random_images).float().div(255).unsqueeze(1)).reshape(len(out), -1).numpy()
    np.testing.assert_allclose(out, by_hand / np.linalg.norm(by_hand, axis=1, keepdims=True), atol=1e-5)
    # Registered by name like the built-ins.
    register_descriptor("tiny", lambda **kw: TorchDescriptor(net, name="tiny", **kw), overwrite=True)
    assert isinstance(get_descriptor("tiny"), ImageDescriptor)
    np.testing.assert_allclose(get_descriptor("tiny").compute(random_images), out, atol=1e-5)


def test_torch_plugin_custom_preprocess_and_errors(random_images: np.ndarray) -> None:
    torch.manual_seed(1)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(16 * 32, 8))

    def prep(images: np.ndarray) -> torch.Tensor:
        small = np.stack([cv2.resize(im, (32, 16), interpolation=cv2.INTER_AREA) for im in images])
        return torch.from_numpy(small).float().sub(128.0).div(64.0)

    out = TorchDescriptor(net, preprocess=prep, dim=8).compute(random_images)
    assert out.shape == (len(random_images), 8)
    with pytest.raises(VprfuseError, match="expected dim=9"):
        TorchDescriptor(net, preprocess=prep, dim=9).compute(random_images)
    with pytest.raises(TypeError, match="torch.nn.Module"):
        TorchDescriptor(lambda x: x)
    with pytest.raises(VprfuseError, match="must return a tensor"):
        TorchDescriptor(torch.nn.Identity(), preprocess=lambda im: torch.zeros(1, 3)).compute(random_images)
