"""A run's inputs: a traverse file (.npz) or a bag log read with topic settings, and the monitor files.

``vprfuse compare`` and ``vprfuse sweep`` read their inputs through these functions, so the same bag with the same
settings gives the same traverse in both.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from vprfuse.errors import ConfigError, DataError, MonitorFileError

__all__ = [
    "BAG_SUFFIXES",
    "bag_settings",
    "content_digest",
    "input_kind",
    "load_monitors",
    "parse_window",
    "read_bag",
    "read_log",
]

#: File endings of bag logs (a ROS2 bag may also be a folder).
BAG_SUFFIXES: tuple[str, ...] = (".bag", ".mcap", ".db3")


def input_kind(path: str | os.PathLike[str], role: str) -> Literal["traverse", "bag"]:
    """Whether ``path`` is a traverse file or a bag log.

    Raises
    ------
    DataError
        ``path`` is missing, or neither a ``.npz`` nor a bag.
    """
    p = Path(path)
    if not p.exists():
        raise DataError(f"{p}: {role} not found (expected a traverse .npz from 'vprfuse extract' or a bag)")
    if p.suffix == ".npz":
        return "traverse"
    if p.is_dir() or p.suffix in BAG_SUFFIXES:
        return "bag"
    raise DataError(f"{p}: {role} must be a .npz traverse file or a bag (.bag, .mcap, .db3 or a ROS2 bag folder)")


def bag_settings(topics: Mapping[str, Any], extract: Mapping[str, Any]) -> dict[str, Any]:
    """Keyword arguments of :func:`vprfuse.datasets.read_traverse` for topic names and extraction defaults.

    Parameters
    ----------
    topics : mapping
        ``image``, ``odom``, ``gt``, ``descriptor`` topic names (missing ones are None).
    extract : mapping
        ``descriptor`` (image descriptor, default ``"hog"``; used only for an image topic without a descriptor
        topic), ``rate_hz`` (default 10), ``allow_partial`` and ``allow_gaps`` (default False), ``max_speed`` (m/s) and
        ``max_yaw_rate`` (rad/s) (defaults of :mod:`vprfuse.datasets.bags.motion`), ``datum`` (lat deg, lon deg,
        alt m: the origin a NavSatFix ground truth becomes metres about; default its first fix).
    """
    from vprfuse.datasets.bags.motion import MAX_SPEED_MPS, MAX_YAW_RATE_RPS

    image, desc_topic = topics.get("image"), topics.get("descriptor")
    return {
        "image_topic": image,
        "odom_topic": topics.get("odom"),
        "gt_topic": topics.get("gt"),
        "descriptor_topic": desc_topic,
        "rate_hz": extract.get("rate_hz", 10.0),
        "descriptor": extract.get("descriptor", "hog") if image and not desc_topic else None,
        "allow_partial": bool(extract.get("allow_partial", False)),
        "allow_gaps": bool(extract.get("allow_gaps", False)),
        "max_speed": extract.get("max_speed", MAX_SPEED_MPS),
        "max_yaw_rate": extract.get("max_yaw_rate", MAX_YAW_RATE_RPS),
        # only where given: the settings are part of a sweep's resume keys, which must not change for old runs
        **({"datum": tuple(extract["datum"])} if extract.get("datum") is not None else {}),
    }


def read_bag(
    path: str | os.PathLike[str], settings: Mapping[str, Any], keep_images: bool | None = None, progress: bool = False
):
    """Read a bag into a :class:`~vprfuse.datasets.traverse.Traverse` with :func:`bag_settings` ``settings``."""
    from vprfuse.datasets.bags import read_traverse

    return read_traverse(path, **settings, keep_images=keep_images, progress=progress)


def parse_window(text: str | None, where: str = "--window") -> tuple[float, float] | None:
    """``"START:END"`` in seconds (either side may be empty: from the start, to the end) as ``(start, end)``."""
    import math

    if text is None:
        return None
    start, sep, end = str(text).partition(":")
    if not sep:
        raise ConfigError(f"{where}: expected START:END in seconds (e.g. 600:1390, or 1390: to the end), got {text!r}")
    try:
        lo = float(start) if start.strip() else -math.inf
        hi = float(end) if end.strip() else math.inf
    except ValueError:
        raise ConfigError(f"{where}: expected START:END in seconds, got {text!r}") from None
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise ConfigError(f"{where}: expected START < END, got {text!r}")
    return lo, hi


def read_log(
    path: str | os.PathLike[str],
    noise: str | None = None,
    window: tuple[float, float] | None = None,
    tolerance_m: float | None = None,
):
    """A matched-log folder (:func:`vprfuse.datasets.matched_log.read_matched_log`), its odometry variances read
    per ``noise`` (None: as the log says), cut to the query frames in ``window`` (s), with ``tolerance_m`` (m) in
    place of the log's where given."""
    import dataclasses

    from vprfuse.datasets.matched_log import read_matched_log

    log = read_matched_log(path, noise=noise)
    if window is not None:
        log = log.window(*window)
    if tolerance_m is not None:
        log = dataclasses.replace(log, tolerance_m=float(tolerance_m))
    return log


#: The monitor kind each baseline gate needs.
BASELINE_KINDS = {"svm": "svm", "np": "threshold", "nr": "threshold"}


def load_monitors(
    monitor: str | os.PathLike[str] | None, baselines: Mapping[str, str | os.PathLike[str]] | None = None
) -> dict[str, Any]:
    """The gates of a run: ``{"monitor": primary, "svm"/"np"/"nr": baseline, ...}`` loaded from their files (no
    ``"monitor"`` where ``monitor`` is None: a run whose policies read none)."""
    from vprfuse.integrity.monitor import load_monitor

    out = {}
    if monitor is not None:
        p = Path(monitor)
        if not p.exists():
            raise MonitorFileError(f"{p}: monitor file not found; train one with 'vprfuse train'")
        out["monitor"] = load_monitor(p)
    for name, path in (baselines or {}).items():
        if name not in BASELINE_KINDS:
            raise ConfigError(f"baseline {name!r}: expected one of {', '.join(BASELINE_KINDS)}")
        if not Path(path).exists():
            raise MonitorFileError(f"{path}: baseline monitor file not found")
        mon = load_monitor(path)
        if mon.kind != BASELINE_KINDS[name]:
            raise MonitorFileError(
                f"{path}: field 'kind' is {mon.kind!r}, but baseline {name} needs a {BASELINE_KINDS[name]!r} "
                f"monitor (vprfuse train --kind {BASELINE_KINDS[name]})"
            )
        out[name] = mon
    return out


def content_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes, or of a folder's files (relative names and bytes, in sorted order)."""
    p = Path(path)
    if p.is_file():
        with p.open("rb") as fh:
            return hashlib.file_digest(fh, "sha256").hexdigest()
    h = hashlib.sha256()
    for f in sorted(q for q in p.rglob("*") if q.is_file()):
        h.update(f.relative_to(p).as_posix().encode() + b"\0" + content_digest(f).encode())
    return h.hexdigest()
