"""PCA whitening of descriptors, fitted on a reference traverse and applied to every query matched against it.

Whitening rotates descriptors onto the principal axes of the reference set and scales each axis to unit variance,
so that the few directions shared by every image of the route (sky, rails, image-wide brightness) stop dominating
the distance. The map is ``y = l2_normalise((x - mean) @ projection)``; :meth:`PCAWhitening.fit` learns ``mean``
``[D]`` and ``projection`` ``[D, k]`` from the reference descriptors alone (no labels), and the same map must be
applied to the query, which is why it is saved with the reference traverse (:class:`~vprfuse.datasets.traverse.
Traverse` field ``whitening``).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from vprfuse.datasets.descriptors import l2_normalise
from vprfuse.errors import ConfigError, DataError

if TYPE_CHECKING:
    from vprfuse.datasets.traverse import Traverse

__all__ = ["PCAWhitening", "WHITENED_SUFFIX", "whiten", "whitened_name"]

#: Appended to a descriptor's name once whitened ("cnn" -> "cnn+pcaw"), so monitors refuse a mix of the two.
WHITENED_SUFFIX = "+pcaw"

# Eigenvalues below this share of the largest are floored to it: the last axes of a few-hundred-image reference
# are mostly noise and would otherwise be blown up without bound.
_EIG_FLOOR = 1e-4


def whitened_name(name: str | None) -> str:
    """Descriptor name after whitening: ``name + "+pcaw"`` (idempotent)."""
    base = str(name or "descriptor")
    return base if base.endswith(WHITENED_SUFFIX) else base + WHITENED_SUFFIX


@dataclass(frozen=True)
class PCAWhitening:
    """An affine map ``x -> l2_normalise((x - mean) @ projection)`` learned from reference descriptors.

    Attributes
    ----------
    mean : ndarray, shape (D,), float32
        Mean reference descriptor.
    projection : ndarray, shape (D, k), float32
        Principal axes scaled by ``1 / sqrt(eigenvalue)``, largest eigenvalue first.
    """

    mean: np.ndarray
    projection: np.ndarray

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, dtype=np.float32)
        proj = np.asarray(self.projection, dtype=np.float32)
        if mean.ndim != 1 or proj.ndim != 2 or proj.shape[0] != mean.shape[0] or proj.shape[1] < 1:
            raise DataError(
                f"whitening: 'mean' must have shape (D,) and 'projection' (D, k), got {mean.shape} and {proj.shape}"
            )
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(proj))):
            raise DataError("whitening: 'mean' or 'projection' has NaN or infinite values")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "projection", proj)

    @property
    def input_dim(self) -> int:
        """``D``, the length of the descriptors it takes."""
        return int(self.mean.shape[0])

    @property
    def dim(self) -> int:
        """``k``, the length of the whitened descriptors."""
        return int(self.projection.shape[1])

    @property
    def fingerprint(self) -> str:
        """Short hash of the map: two traverses whitened alike carry the same one."""
        h = hashlib.sha256(self.mean.tobytes())
        h.update(self.projection.tobytes())
        return h.hexdigest()[:16]

    @classmethod
    def fit(cls, descriptors: np.ndarray, dim: int | None = None) -> PCAWhitening:
        """Learn the whitening of reference descriptors.

        Parameters
        ----------
        descriptors : ndarray, shape (N, D)
            Reference descriptors (N >= 2).
        dim : int, optional
            Output length ``k`` (default ``min(D, N - 1)``, the most the reference supports).

        Raises
        ------
        ConfigError
            ``dim`` not an integer in ``[1, min(D, N - 1)]``.
        DataError
            Fewer than two descriptors, or all identical.
        """
        x = np.asarray(descriptors, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] < 2:
            raise DataError(f"whitening: needs at least 2 reference descriptors of shape (N, D), got {x.shape}")
        n, d = x.shape
        k_max = min(d, n - 1)
        if dim is None:
            k = k_max
        elif isinstance(dim, bool) or not isinstance(dim, int | np.integer) or not 1 <= dim <= k_max:
            raise ConfigError(
                f"argument 'dim': whitening dimension must be an integer in [1, {k_max}] "
                f"(min of descriptor length {d} and references - 1 = {n - 1}), got {dim!r}"
            )
        else:
            k = int(dim)
        mean = x.mean(axis=0)
        _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
        eig = s[:k] ** 2 / (n - 1)
        if eig[0] <= 0:
            raise DataError("whitening: the reference descriptors are all identical; nothing to whiten")
        eig = np.maximum(eig, _EIG_FLOOR * eig[0])
        # SVD axes have an arbitrary sign: fix it (largest |component| positive) so a fit is reproducible.
        axes = vt[:k]
        signs = np.sign(axes[np.arange(k), np.argmax(np.abs(axes), axis=1)])
        axes = axes * np.where(signs == 0, 1.0, signs)[:, None]
        return cls(mean=mean, projection=(axes.T / np.sqrt(eig)))

    def apply(self, descriptors: np.ndarray) -> np.ndarray:
        """Whitened, L2-normalised descriptors, shape (N, k), float32.

        Raises
        ------
        DataError
            Descriptors of another length than :attr:`input_dim`.
        """
        x = np.asarray(descriptors, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise DataError(
                f"whitening: descriptors of shape {x.shape} given, expected (N, {self.input_dim}) like the reference "
                "it was fitted on"
            )
        return l2_normalise((x - self.mean) @ self.projection)

    def describe(self) -> dict[str, Any]:
        """JSON facts for traverse metadata: dimensions and fingerprint."""
        return {"input_dim": self.input_dim, "dim": self.dim, "fingerprint": self.fingerprint}


def whiten(traverse: Traverse, like: Traverse | PCAWhitening | None = None, dim: int | None = None) -> Traverse:
    """A copy of ``traverse`` with whitened descriptors and the whitening attached.

    Parameters
    ----------
    traverse : Traverse
        With raw (not yet whitened) descriptors.
    like : Traverse or PCAWhitening, optional
        Apply this whitening (a reference traverse's, for a query); default: fit one on ``traverse`` itself (it is
        the reference).
    dim : int, optional
        Output length when fitting (see :meth:`PCAWhitening.fit`); not allowed with ``like``.

    Returns
    -------
    Traverse
        ``metadata["descriptor"]`` gains the ``+pcaw`` suffix, ``metadata["descriptor_dim"]`` is ``k`` and
        ``metadata["whitening"]`` holds the dimensions, the fingerprint and where it was fitted.

    Raises
    ------
    DataError
        No descriptors, already whitened, a ``like`` traverse without whitening or of another descriptor.
    """
    src = traverse.source
    if traverse.descriptors is None:
        raise DataError(f"{src}: field 'descriptors' is missing; there is nothing to whiten")
    if traverse.whitening is not None:
        raise DataError(f"{src}: the descriptors are already whitened ({traverse.metadata.get('descriptor')!r})")
    name = traverse.metadata.get("descriptor")
    if like is None:
        w = PCAWhitening.fit(traverse.descriptors, dim)
        fitted_on = src
    else:
        if dim is not None:
            raise ConfigError("argument 'dim': give it only when fitting a whitening, not with 'like'")
        if isinstance(like, PCAWhitening):
            w, fitted_on = like, None
        else:
            if like.whitening is None:
                raise DataError(
                    f"{like.source}: has no whitening to apply (field 'whitening'); extract it with --whiten"
                )
            ref_name = like.metadata.get("descriptor")
            if name and ref_name and whitened_name(name) != ref_name:
                raise DataError(
                    f"{src}: descriptors {name!r} cannot take the whitening of {like.source}, fitted on {ref_name!r}"
                )
            w, fitted_on = like.whitening, like.metadata.get("whitening", {}).get("fitted_on", like.source)
    desc = w.apply(traverse.descriptors)
    meta = dict(traverse.metadata)
    meta["descriptor"] = whitened_name(name)
    meta["descriptor_dim"] = w.dim
    meta["whitening"] = {**w.describe(), "fitted_on": fitted_on}
    return replace(traverse, descriptors=desc, metadata=meta, whitening=w)
