"""Image -> place descriptor: the classic VPR front ends and a plug-in point for learned ones.

Every descriptor maps a batch of uint8 images, ``[N, H, W]`` (grey) or ``[N, H, W, 3]`` (BGR), to an
L2-normalised ``float32 [N, d]`` array, so that the Euclidean distance between two descriptors lies in
``[0, 2]`` and the best match is the arg-min distance (docs/paper.md §2).

Built-ins
---------
``"sad"``
    The SeqSLAM front end (Milford & Wyeth 2012): grey, resize to a small thumbnail, normalise every
    ``patch x patch`` block to zero mean and unit variance, flatten. SeqSLAM compares thumbnails by the sum of
    absolute differences (SAD); here the vector is L2-normalised and compared by Euclidean distance. Every block
    with any contrast has sum of squares ``patch**2`` after normalisation, so the raw vector's norm is the same
    constant ``sqrt(n_pixels)`` for all images (flat blocks, which become zeros, are the only exception): the
    L2-normalised Euclidean distance is then exactly ``sqrt(SSD / n_pixels)``, a monotone function of the sum
    of squared differences. SSD and SAD rank references very similarly but not identically
    (``tests/test_descriptors.py`` measures the agreement); the Euclidean form is what the integrity features
    of docs/paper.md §1 expect.
``"hog"``
    ``cv2.HOGDescriptor`` over a small window (default 64x32 px, 16 px blocks, 8 px stride and cells,
    9 bins: 756 values), the image resized to the window, then L2-normalised as a whole.

``"cnn"``
    An ImageNet-trained EfficientNet-Lite0 cut at an intermediate layer, GeM-pooled over a grid of cells
    (:mod:`vprfuse.datasets.cnn`); needs the optional ``vprfuse[cnn]`` packages, which ship the weights.

Learned descriptors
-------------------
Wrap any torch module with :class:`TorchDescriptor` and, optionally, make it available by name::

    register_descriptor("mynet", lambda **kw: TorchDescriptor(MyNet().load_state_dict(...), name="mynet", **kw))
    desc = get_descriptor("mynet")

vprfuse downloads no weights; ``"cnn"``'s come from an installed package.

One module, over 500 lines, because it is one registry: each descriptor is a few dozen lines and they share the
normalisation and the checks.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from vprfuse.errors import ConfigError, DataError

__all__ = [
    "ImageDescriptor",
    "SADDescriptor",
    "HOGDescriptor",
    "TorchDescriptor",
    "get_descriptor",
    "register_descriptor",
    "available_descriptors",
    "check_images",
    "l2_normalise",
    "MIN_ROW_NORM",
    "normalise_rows",
]

_EPS = 1e-12
#: Descriptor rows of a smaller Euclidean norm are refused by :func:`normalise_rows`: float32 holds such a row's
#: values only as subnormals (with few significant bits), so its direction is no longer what was computed.
MIN_ROW_NORM = 1e-35


def check_images(images: Any, what: str = "images") -> np.ndarray:
    """Validate a batch of images and return it as a uint8 ndarray.

    Parameters
    ----------
    images : array-like, shape (N, H, W) or (N, H, W, 3), uint8
        Grey or BGR images.
    what : str
        Name used in the error message (the argument or file the images came from).

    Raises
    ------
    DataError
        When the dtype is not uint8 or the shape is not one of the two above.
    """
    a = np.asarray(images)
    if a.dtype != np.uint8:
        raise DataError(f"{what}: dtype must be uint8, got {a.dtype}")
    if not (a.ndim == 3 or (a.ndim == 4 and a.shape[-1] == 3)):
        raise DataError(f"{what}: shape must be (N, H, W) grey or (N, H, W, 3) BGR, got {a.shape}")
    if a.shape[1] < 1 or a.shape[2] < 1:
        raise DataError(f"{what}: images must be at least 1x1 pixels, got {a.shape}")
    return a


def to_grey(images: np.ndarray) -> np.ndarray:
    """BGR ``[N, H, W, 3]`` -> grey ``[N, H, W]`` uint8 (ITU-R BT.601 weights, as ``cv2.COLOR_BGR2GRAY``)."""
    if images.ndim == 3:
        return images
    w = np.array([0.114, 0.587, 0.299], dtype=np.float32)
    return np.clip(np.rint(images.astype(np.float32) @ w), 0, 255).astype(np.uint8)


def l2_normalise(x: np.ndarray) -> np.ndarray:
    """Rows of ``x`` (shape (N, d)) scaled to unit Euclidean norm, float32; all-zero rows stay zero."""
    x = np.asarray(x, dtype=np.float32)
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return (x / np.maximum(norm, _EPS)).astype(np.float32, copy=False)


def normalise_rows(d: np.ndarray, source: object, field: str) -> np.ndarray:
    """Descriptors ``d`` (shape (N, dim), finite) with every row of unit Euclidean norm, float32, checked.

    Rows of any scale are normalised in float64 (a row scaled by 1e-30 gets the direction it had); rows already of
    unit norm within 1e-6 are kept bit for bit. A zero row, a row below :data:`MIN_ROW_NORM` and a set of two or
    more rows that are all the same (it cannot tell one place from another) are refused.

    Parameters
    ----------
    d : ndarray, shape (N, dim)
    source : path-like
        The file, for the message.
    field : str
        The field or topic, for the message.

    Raises
    ------
    DataError
        Naming ``source``, ``field`` and the first bad row.
    """
    from vprfuse.errors import DataError

    d = np.asarray(d, dtype=np.float32)
    x = d.astype(np.float64)
    peak = np.abs(x).max(axis=1, keepdims=True) if x.size else np.zeros((d.shape[0], 1))
    # norm of the row scaled by its largest value first: no underflow of the squares at any scale
    norm = peak[:, 0] * np.linalg.norm(x / np.where(peak > 0, peak, 1.0), axis=1)
    low = np.flatnonzero(norm < MIN_ROW_NORM)
    if low.size:
        i = int(low[0])
        what = "is all zeros" if norm[i] == 0 else f"has Euclidean norm {norm[i]:.3g}"
        raise DataError(
            f"{source}: {field} row {i} {what} ({low.size} of {len(d)} rows below {MIN_ROW_NORM:g}); expected "
            "descriptors with a direction (a failed or empty computation?)"
        )
    unit = np.abs(norm - 1.0) <= 1e-6
    out = d.copy()
    out[~unit] = (x[~unit] / norm[~unit, None]).astype(np.float32)
    if len(out) >= 2 and not (out != out[0]).any():
        raise DataError(
            f"{source}: {field}: all {len(out)} rows are the same descriptor; expected one per image that tells "
            "places apart (a constant or placeholder output?)"
        )
    return out


def _resize(images: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Resize grey images ``[N, H, W]`` to ``(W, H) = size_wh`` with area averaging (cheap anti-aliasing)."""
    w, h = size_wh
    if images.shape[1:3] == (h, w):
        return images
    interp = cv2.INTER_AREA if (w <= images.shape[2] and h <= images.shape[1]) else cv2.INTER_LINEAR
    out = np.empty((images.shape[0], h, w), dtype=images.dtype)
    for i, im in enumerate(images):
        out[i] = cv2.resize(im, (w, h), interpolation=interp)
    return out


class ImageDescriptor(ABC):
    """A batched image -> descriptor map.

    Subclasses implement :meth:`_compute_batch`; :meth:`compute` validates, chunks and L2-normalises.

    Attributes
    ----------
    name : str
        Registry name, recorded in traverse metadata.
    dim : int or None
        Descriptor length ``d`` (None for a plug-in whose output size is only known after the first batch).
    batch_size : int
        Images per chunk (bounds memory; the result does not depend on it).
    """

    name: str = "descriptor"
    batch_size: int = 1024

    @property
    @abstractmethod
    def dim(self) -> int | None: ...

    @property
    def params(self) -> dict[str, Any]:
        """JSON-serialisable construction parameters (stored with traverses)."""
        return {"name": self.name}

    @abstractmethod
    def _compute_batch(self, images: np.ndarray) -> np.ndarray:
        """Raw (not yet normalised) descriptors of one validated chunk, shape (n, d)."""

    def compute(self, images: Any, progress: bool = False) -> np.ndarray:
        """Describe a batch of images.

        Parameters
        ----------
        images : ndarray, shape (N, H, W) or (N, H, W, 3), uint8
            Grey or BGR images; one image must still be given as a batch of one.
        progress : bool
            Show a tqdm bar over the chunks.

        Returns
        -------
        ndarray, shape (N, d), float32
            L2-normalised descriptors, row ``i`` for image ``i``.
        """
        a = check_images(images)
        chunks = []
        starts = range(0, a.shape[0], self.batch_size)
        for s in tqdm(starts, desc=f"descriptor {self.name}", unit="batch", disable=not progress):
            raw = np.asarray(self._compute_batch(a[s : s + self.batch_size]), dtype=np.float32)
            chunks.append(l2_normalise(raw.reshape(raw.shape[0], -1)))
        if not chunks:
            return np.zeros((0, self.dim or 0), dtype=np.float32)
        return np.concatenate(chunks, axis=0)

    def __call__(self, images: Any, progress: bool = False) -> np.ndarray:
        return self.compute(images, progress=progress)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items() if k != "name")
        return f"{type(self).__name__}({args})"


def _positive_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ConfigError(f"argument {what!r}: expected a positive integer, got {value!r}")
    return int(value)


class SADDescriptor(ImageDescriptor):
    """Patch-normalised thumbnail (SeqSLAM front end), compared by Euclidean distance.

    Parameters
    ----------
    width, height : int
        Thumbnail size in pixels (default 64 x 32, SeqSLAM's usual size). Each must be a multiple of ``patch``.
    patch : int
        Side of the square normalisation block in thumbnail pixels (default 8).
    batch_size : int
        Images per chunk.

    Notes
    -----
    Output length ``d = width * height``. A block without contrast becomes zeros rather than NaN.
    See the module docstring for the relation between this distance, SSD and SAD.
    """

    name = "sad"

    def __init__(self, width: int = 64, height: int = 32, patch: int = 8, batch_size: int = 1024) -> None:
        self.width = _positive_int(width, "width")
        self.height = _positive_int(height, "height")
        self.patch = _positive_int(patch, "patch")
        self.batch_size = _positive_int(batch_size, "batch_size")
        if self.width % self.patch or self.height % self.patch:
            raise ConfigError(
                f"argument 'patch': thumbnail {self.width}x{self.height} must be a multiple of patch={self.patch}"
            )

    @property
    def dim(self) -> int:
        return self.width * self.height

    @property
    def params(self) -> dict[str, Any]:
        return {"name": self.name, "width": self.width, "height": self.height, "patch": self.patch}

    def thumbnails(self, images: np.ndarray) -> np.ndarray:
        """Patch-normalised thumbnails before flattening, shape (N, height, width), float32."""
        small = _resize(to_grey(check_images(images)), (self.width, self.height)).astype(np.float32)
        n, p = small.shape[0], self.patch
        blocks = small.reshape(n, self.height // p, p, self.width // p, p)
        mean = blocks.mean(axis=(2, 4), keepdims=True)
        std = blocks.std(axis=(2, 4), keepdims=True)
        # A flat block carries no information: zeros, not NaN (std < 1e-3 grey levels).
        norm = np.where(std > 1e-3, (blocks - mean) / np.maximum(std, 1e-3), 0.0)
        return norm.reshape(n, self.height, self.width).astype(np.float32)

    def _compute_batch(self, images: np.ndarray) -> np.ndarray:
        return self.thumbnails(images).reshape(images.shape[0], -1)


class HOGDescriptor(ImageDescriptor):
    """Histogram of oriented gradients of the whole (resized, grey) image, ``cv2.HOGDescriptor``.

    Parameters
    ----------
    width, height : int
        Detection window the image is resized to, pixels (default 64 x 32).
    block, stride, cell : int
        Block side, block stride and cell side in pixels (defaults 16, 8, 8; OpenCV requires
        ``(window - block) % stride == 0`` and ``block % cell == 0``).
    nbins : int
        Orientation bins (unsigned gradients, default 9).
    batch_size : int
        Images per chunk.

    Notes
    -----
    ``d = blocks_x * blocks_y * (block / cell)**2 * nbins``: 756 with the defaults. OpenCV normalises each
    block (L2-Hys); the concatenation is then L2-normalised as a whole.
    """

    name = "hog"

    def __init__(
        self,
        width: int = 64,
        height: int = 32,
        block: int = 16,
        stride: int = 8,
        cell: int = 8,
        nbins: int = 9,
        batch_size: int = 1024,
    ) -> None:
        self.width = _positive_int(width, "width")
        self.height = _positive_int(height, "height")
        self.block = _positive_int(block, "block")
        self.stride = _positive_int(stride, "stride")
        self.cell = _positive_int(cell, "cell")
        self.nbins = _positive_int(nbins, "nbins")
        self.batch_size = _positive_int(batch_size, "batch_size")
        for side, name in ((self.width, "width"), (self.height, "height")):
            if side < self.block or (side - self.block) % self.stride:
                raise ConfigError(
                    f"argument {name!r}: {side} px must be >= block={self.block} and (size - block) a multiple "
                    f"of stride={self.stride}"
                )
        if self.block % self.cell or self.block % self.stride:
            raise ConfigError(
                f"argument 'cell'/'stride': block={self.block} must be a multiple of cell={self.cell} "
                f"and of stride={self.stride}"
            )
        self._hog = cv2.HOGDescriptor(
            (self.width, self.height),
            (self.block, self.block),
            (self.stride, self.stride),
            (self.cell, self.cell),
            self.nbins,
        )

    @property
    def dim(self) -> int:
        return int(self._hog.getDescriptorSize())

    @property
    def params(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "block": self.block,
            "stride": self.stride,
            "cell": self.cell,
            "nbins": self.nbins,
        }

    def _compute_batch(self, images: np.ndarray) -> np.ndarray:
        small = _resize(to_grey(images), (self.width, self.height))
        out = np.empty((small.shape[0], self.dim), dtype=np.float32)
        for i, im in enumerate(small):
            out[i] = np.asarray(self._hog.compute(np.ascontiguousarray(im))).reshape(-1)
        return out


def default_preprocess(images: np.ndarray) -> Any:
    """uint8 ``[n, H, W]`` or BGR ``[n, H, W, 3]`` -> float32 torch tensor ``[n, C, H, W]`` in [0, 1].

    Grey gives ``C = 1``; BGR is reordered to RGB (``C = 3``), the order torchvision models expect. Apply a
    model's own normalisation (e.g. ImageNet mean/std) in your own ``preprocess``.
    """
    import torch

    x = torch.from_numpy(np.ascontiguousarray(images)).to(torch.float32).div_(255.0)
    if x.ndim == 3:
        return x.unsqueeze(1)
    return x.flip(-1).permute(0, 3, 1, 2).contiguous()


class TorchDescriptor(ImageDescriptor):
    """Plug-in point for learned descriptors: run a user's torch module under ``no_grad`` in eval mode.

    Parameters
    ----------
    module : torch.nn.Module
        Maps a float tensor batch ``[n, C, H, W]`` to ``[n, d]`` (any trailing shape is flattened).
        Its weights are the user's business; vprfuse ships and downloads none.
    preprocess : callable, optional
        uint8 ndarray ``[n, H, W(, 3)]`` -> input tensor for ``module`` (resizing, channel order,
        normalisation). Default :func:`default_preprocess`.
    name : str
        Name recorded in traverse metadata (default ``"torch"``).
    batch_size : int
        Images per forward pass (default 64).
    device : str or torch.device
        Where the module runs; it is moved there once (default ``"cpu"``).
    dim : int, optional
        Output length if known up front; otherwise learned from the first batch.

    Notes
    -----
    Each call switches the module to eval mode (dropout off, batch-norm frozen) and restores its previous
    mode afterwards. Outputs are L2-normalised like every other descriptor.
    """

    def __init__(
        self,
        module: Any,
        preprocess: Callable[[np.ndarray], Any] | None = None,
        name: str = "torch",
        batch_size: int = 64,
        device: Any = "cpu",
        dim: int | None = None,
    ) -> None:
        import torch

        if not isinstance(module, torch.nn.Module):
            raise TypeError(f"argument 'module': expected a torch.nn.Module, got {type(module).__name__}")
        if preprocess is not None and not callable(preprocess):
            raise TypeError(f"argument 'preprocess': expected a callable, got {type(preprocess).__name__}")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"argument 'name': expected a non-empty string, got {name!r}")
        self.device = torch.device(device)
        self.module = module.to(self.device)
        self.preprocess = preprocess or default_preprocess
        self.name = name
        self.batch_size = _positive_int(batch_size, "batch_size")
        self._dim = None if dim is None else _positive_int(dim, "dim")

    @property
    def dim(self) -> int | None:
        return self._dim

    @property
    def params(self) -> dict[str, Any]:
        return {"name": self.name, "module": type(self.module).__name__, "dim": self._dim}

    def _compute_batch(self, images: np.ndarray) -> np.ndarray:
        import torch

        was_training = self.module.training
        self.module.eval()
        try:
            with torch.no_grad():
                x = self.preprocess(images)
                if isinstance(x, torch.Tensor):
                    x = x.to(self.device)
                y = self.module(x)
        finally:
            self.module.train(was_training)
        if not isinstance(y, torch.Tensor) or y.ndim < 1 or y.shape[0] != images.shape[0]:
            shape = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
            raise DataError(
                f"descriptor {self.name!r}: module must return a tensor [n={images.shape[0]}, d], got {shape}"
            )
        out = y.reshape(y.shape[0], -1).detach().to("cpu", torch.float32).numpy()
        if self._dim is None:
            self._dim = int(out.shape[1])
        elif out.shape[1] != self._dim:
            raise DataError(f"descriptor {self.name!r}: module returned d={out.shape[1]}, expected dim={self._dim}")
        if not np.all(np.isfinite(out)):
            raise DataError(f"descriptor {self.name!r}: module returned NaN or infinite values")
        return out


def _cnn(**kwargs: Any) -> ImageDescriptor:
    from vprfuse.datasets.cnn import CNNDescriptor  # lazy: torch and the optional [cnn] packages

    return CNNDescriptor(**kwargs)


# ---- registry ----
_REGISTRY: dict[str, Callable[..., ImageDescriptor]] = {"sad": SADDescriptor, "hog": HOGDescriptor, "cnn": _cnn}


def register_descriptor(name: str, factory: Callable[..., ImageDescriptor], overwrite: bool = False) -> None:
    """Make ``factory(**kwargs) -> ImageDescriptor`` available as ``get_descriptor(name, **kwargs)``.

    Raises :class:`~vprfuse.errors.ConfigError` when ``name`` is taken (unless ``overwrite``), ``TypeError`` when
    ``factory`` is not callable.
    """
    if not isinstance(name, str) or not name:
        raise ConfigError(f"argument 'name': expected a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"argument 'factory': expected a callable, got {type(factory).__name__}")
    if name in _REGISTRY and not overwrite:
        raise ConfigError(f"argument 'name': descriptor {name!r} is already registered (pass overwrite=True)")
    _REGISTRY[name] = factory


def available_descriptors() -> list[str]:
    """Registered descriptor names, sorted."""
    return sorted(_REGISTRY)


def get_descriptor(name: str | ImageDescriptor, **kwargs: Any) -> ImageDescriptor:
    """Build the descriptor registered as ``name`` with constructor arguments ``kwargs``.

    An :class:`ImageDescriptor` instance passed as ``name`` is returned as is, so callers can take either.

    Raises
    ------
    ConfigError
        Unknown name (the message lists the available ones) or arguments the factory does not take.
    """
    if isinstance(name, ImageDescriptor):
        return name
    try:
        factory = _REGISTRY[name]
    except (KeyError, TypeError):
        raise ConfigError(
            f"argument 'descriptor': unknown descriptor {name!r}; available: {', '.join(available_descriptors())}"
        ) from None
    try:
        desc = factory(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"argument 'descriptor': bad arguments for {name!r}: {exc}") from None
    if not isinstance(desc, ImageDescriptor):
        raise TypeError(f"argument 'descriptor': factory for {name!r} returned {type(desc).__name__}")
    return desc
