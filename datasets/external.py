"""Bring your own descriptors: the sampled frames out as PNG files, descriptors computed elsewhere back in.

Out (:func:`write_frames`): ``frame_NNNNNN.png`` per traverse row (grey or BGR as decoded) and ``frames.csv`` with
columns ``index,stamp_ns,file``: the row, its stamp in integer nanoseconds and the PNG's name. Any VPR pipeline
(NetVLAD, AP-GeM, SALAD, MixVPR, ...) can describe them.

In (:func:`read_descriptors`, :func:`attach_descriptors`): a ``.npz`` or ``.h5``/``.hdf5`` file holding
``descriptors`` ``[M, d]`` and ``stamps_ns`` ``[M]`` (int), or only ``descriptors`` with one row per frame in frame
order (also a bare ``.npy`` array). An optional ``name`` (npz entry or HDF5 root attribute) names the descriptor.
Every frame must have a descriptor: stamps match when within :data:`STAMP_TOLERANCE_NS` (exact for the stamps of
``frames.csv``; the margin absorbs the ~0.24 µs resolution of float64 seconds at epoch-scale stamps, so a bag's own
header stamps match too). Rows are L2-normalised like every vprfuse descriptor, whatever their scale; rows already of
unit norm within 1e-6 are kept bit for bit; a zero row and a file whose rows are all the same are refused
(:func:`~vprfuse.datasets.descriptors.normalise_rows`). HDF5 needs ``h5py`` (``pip install 'vprfuse[h5]'``).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vprfuse.datasets.descriptors import normalise_rows
from vprfuse.errors import ConfigError, DataError
from vprfuse.fileio import NPZ_ERRORS, atomic_dir, npz_problem

if TYPE_CHECKING:
    from vprfuse.datasets.traverse import Traverse

__all__ = [
    "FRAMES_CSV",
    "STAMP_TOLERANCE_NS",
    "ExternalDescriptors",
    "attach_descriptors",
    "frame_stamps_ns",
    "read_descriptors",
    "read_frames_csv",
    "write_frames",
]

FRAMES_CSV = "frames.csv"
#: Largest stamp difference (ns) at which a descriptor row is taken for a frame.
STAMP_TOLERANCE_NS = 1000
_SUFFIXES = (".npz", ".h5", ".hdf5", ".npy")


def frame_stamps_ns(traverse: Traverse) -> np.ndarray:
    """The traverse's row stamps as integer nanoseconds, shape (N,), int64 (``frames.csv``'s ``stamp_ns``)."""
    from vprfuse.datasets.bags import seconds_to_ns

    return seconds_to_ns(traverse.times_s)


def write_frames(traverse: Traverse, out_dir: str | os.PathLike[str], replace_existing: bool = False) -> Path:
    """Write every row's image as PNG plus ``frames.csv``; the folder appears whole or not at all.

    Raises
    ------
    DataError
        The traverse has no images (read the bag with its image topic and ``keep_images``).
    FileExistsError
        ``out_dir`` exists and not ``replace_existing`` (only a folder vprfuse wrote is ever replaced).
    """
    import cv2

    if traverse.images is None:
        raise DataError(f"{traverse.source}: field 'images' is missing; there are no frames to write")
    out = Path(out_dir)
    if out.exists() and not replace_existing:
        raise FileExistsError(f"{out}: already exists; pass --force to replace it")
    stamps = frame_stamps_ns(traverse)
    with atomic_dir(out, replace=replace_existing, marker=True) as tmp:
        with open(tmp / FRAMES_CSV, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["index", "stamp_ns", "file"])
            for i, (ns, img) in enumerate(zip(stamps.tolist(), traverse.images, strict=True)):
                name = f"frame_{i:06d}.png"
                if not cv2.imwrite(str(tmp / name), np.ascontiguousarray(img)):
                    raise DataError(f"{out / name}: OpenCV could not write the PNG (image shape {img.shape})")
                w.writerow([i, ns, name])
    return out


def read_frames_csv(path: str | os.PathLike[str]) -> tuple[np.ndarray, list[str]]:
    """Stamps (int64 ns) and PNG file names of a ``frames.csv`` written by :func:`write_frames`."""
    p = Path(path)
    try:
        with open(p, newline="") as fh:
            rows = list(csv.DictReader(fh))
        return np.array([int(r["stamp_ns"]) for r in rows], dtype=np.int64), [r["file"] for r in rows]
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise DataError(f"{p}: not a frames.csv with columns index,stamp_ns,file ({exc})") from None


@dataclass(frozen=True)
class ExternalDescriptors:
    """Descriptors read from a file: ``descriptors`` ``[M, d]`` float32, ``stamps_ns`` ``[M]`` int64 or None."""

    path: Path
    descriptors: np.ndarray
    stamps_ns: np.ndarray | None
    name: str | None


def _read_npz(p: Path) -> dict:
    try:
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except NPZ_ERRORS as exc:
        raise DataError(f"{p}: cannot read as .npz ({npz_problem(exc)})") from None


def _read_h5(p: Path) -> dict:
    try:
        import h5py
    except ImportError:
        raise ConfigError(f"{p}: reading HDF5 needs the optional package h5py; install it: pip install h5py") from None
    try:
        with h5py.File(p, "r") as f:
            out = {k: np.asarray(f[k]) for k in ("descriptors", "stamps_ns") if k in f}
            if "name" in f.attrs:
                out["name"] = np.asarray(f.attrs["name"])
            return out
    except OSError as exc:
        raise DataError(f"{p}: cannot read as HDF5 ({exc})") from None


def read_descriptors(path: str | os.PathLike[str]) -> ExternalDescriptors:
    """Read and check a descriptor file (formats in the module docstring).

    Raises
    ------
    DataError
        Missing file or field, wrong shape or dtype, NaN/inf, duplicate or unsorted-but-repeated stamps.
    ConfigError
        Unknown suffix, or HDF5 without h5py.
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: descriptor file not found")
    suffix = p.suffix.lower()
    if suffix not in _SUFFIXES:
        raise ConfigError(f"{p}: descriptor file must be {', '.join(_SUFFIXES)}, got {suffix or 'no suffix'!r}")
    if suffix == ".npy":
        try:
            fields = {"descriptors": np.load(p, allow_pickle=False)}
        except NPZ_ERRORS as exc:
            raise DataError(f"{p}: cannot read as .npy ({npz_problem(exc)})") from None
    elif suffix == ".npz":
        fields = _read_npz(p)
    else:
        fields = _read_h5(p)
    if "descriptors" not in fields:
        raise DataError(f"{p}: no field 'descriptors' (expected an [M, d] array; fields: {sorted(fields)})")
    d = np.asarray(fields["descriptors"])
    if d.ndim != 2 or d.shape[0] == 0 or d.shape[1] == 0 or d.dtype.kind not in "fiu":
        raise DataError(f"{p}: field 'descriptors' must be a non-empty numeric [M, d] array, got {d.dtype} {d.shape}")
    d = d.astype(np.float32, copy=False)
    bad = np.flatnonzero(~np.isfinite(d).all(axis=1))
    if bad.size:
        raise DataError(f"{p}: field 'descriptors' has NaN or infinite values in row {int(bad[0])}")
    stamps = None
    if "stamps_ns" in fields:
        s = np.asarray(fields["stamps_ns"])
        if s.ndim != 1 or s.shape[0] != d.shape[0] or s.dtype.kind not in "iu":
            raise DataError(
                f"{p}: field 'stamps_ns' must be integer nanoseconds of shape ({d.shape[0]},), got {s.dtype} {s.shape}"
            )
        stamps = s.astype(np.int64)
        uniq, counts = np.unique(stamps, return_counts=True)
        if np.any(counts > 1):
            raise DataError(f"{p}: field 'stamps_ns' repeats stamp {int(uniq[np.argmax(counts > 1)])} ns")
    name = None
    if "name" in fields:
        raw = np.asarray(fields["name"])
        name = raw.item().decode() if isinstance(raw.item(), bytes) else str(raw.item())
    return ExternalDescriptors(p, d, stamps, name or None)


def attach_descriptors(
    traverse: Traverse, external: ExternalDescriptors, name: str | None = None, tolerance_ns: int = STAMP_TOLERANCE_NS
) -> Traverse:
    """A copy of ``traverse`` whose descriptors are ``external``'s rows for its frames.

    Parameters
    ----------
    traverse : Traverse
    external : ExternalDescriptors
    name : str, optional
        Descriptor name to record (default the file's ``name``, else ``"external"``); monitors trained on one
        name refuse traverses of another.
    tolerance_ns : int
        Stamp matching margin.

    Raises
    ------
    DataError
        A frame without a descriptor (the first such frame and its stamp are named), or a row count that is not
        the frame count when the file has no stamps.
    """
    p, d = external.path, external.descriptors
    n = len(traverse)
    if external.stamps_ns is None:
        if d.shape[0] != n:
            raise DataError(
                f"{p}: {d.shape[0]} descriptor rows without 'stamps_ns', but the log has {n} sampled frames; give one "
                "row per frame in frame order, or add 'stamps_ns' (see frames.csv from --images-out)"
            )
        rows = np.arange(n)
    else:
        frames = frame_stamps_ns(traverse)
        order = np.argsort(external.stamps_ns, kind="stable")
        sorted_ns = external.stamps_ns[order]
        pos = np.clip(np.searchsorted(sorted_ns, frames), 1, len(sorted_ns) - 1) if len(sorted_ns) > 1 else None
        if pos is None:
            nearest = np.zeros(n, dtype=np.int64)
        else:
            left, right = sorted_ns[pos - 1], sorted_ns[pos]
            nearest = np.where(np.abs(frames - left) <= np.abs(right - frames), pos - 1, pos)
        gap = np.abs(sorted_ns[nearest] - frames)
        missing = np.flatnonzero(gap > tolerance_ns)
        if missing.size:
            i = int(missing[0])
            raise DataError(
                f"{p}: no descriptor for frame {i} at stamp {int(frames[i])} ns (nearest row is {int(gap[i])} ns away; "
                f"{missing.size} of {n} frames lack one); field 'stamps_ns' must cover every sampled frame"
            )
        rows = order[nearest]
    desc = normalise_rows(d[rows], p, "field 'descriptors'")
    meta = dict(traverse.metadata)
    meta["descriptor"] = name or external.name or "external"
    meta["descriptor_dim"] = int(desc.shape[1])
    meta["descriptor_file"] = str(p)
    return replace(traverse, descriptors=desc, metadata=meta, whitening=None)
