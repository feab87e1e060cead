"""A synthetic world on disk: bag logs of every preset and condition and a ``manifest.json`` describing the pairs."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal, cast

from tqdm import tqdm

from vprfuse.datasets.synthetic.presets import CONDITIONS, PRESETS, preset_spec
from vprfuse.datasets.synthetic.traverses import make_pair
from vprfuse.errors import ConfigError
from vprfuse.fileio import atomic_file

__all__ = ["write_world"]

_BAG_SUFFIX = {"ros1": ".bag", "ros2-sqlite": "", "ros2-mcap": ""}


def write_world(
    out_dir: str | os.PathLike[str],
    format: str = "ros1",
    seed: int = 0,
    presets: Sequence[str] = PRESETS,
    conditions: Sequence[str] = CONDITIONS,
    image_format: str = "raw",
    length_m: float | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> list[Path]:
    """Write synthetic traverses as bag logs, plus ``manifest.json`` describing the pairs.

    For each preset one reference bag ``<preset>_reference`` (shared by the conditions) and one query bag per
    condition ``<preset>_<condition>_query`` are written with :func:`vprfuse.datasets.bags.write_bag` on its default
    topics (``/camera/image_raw`` mono8, ``/odom`` wheel odometry, ``/ground_truth/odom`` map-frame ground
    truth). ROS1 bags end in ``.bag``; ROS2 bags are folders.

    Parameters
    ----------
    out_dir : path-like
        Created if missing.
    format : {"ros1", "ros2-sqlite", "ros2-mcap"}
    seed : int
    presets, conditions : sequence of str
        Subsets of :data:`PRESETS` and :data:`CONDITIONS`.
    image_format : {"raw", "compressed"}
        Raw ``sensor_msgs/Image`` or lossless PNG ``sensor_msgs/CompressedImage``.
    length_m : float, optional
        Route length override (see :func:`make_pair`).
    overwrite : bool
        Replace existing bags of the same names.
    progress : bool
        Show a tqdm bar over the pairs.

    Returns
    -------
    list of Path
        The written bags, in manifest order. ``out_dir/manifest.json`` (written atomically) lists
        ``{"preset", "condition", "reference", "query", "tolerance_m", "route_length_m"}`` per pair with paths
        relative to ``out_dir``, plus ``seed``, ``format``, ``image_format`` and the topics.
    """
    from vprfuse.datasets.bags import BagTopics, write_bag  # lazy: only this function needs rosbags

    if format not in _BAG_SUFFIX:
        raise ConfigError(f"argument 'format': expected one of {', '.join(_BAG_SUFFIX)}, got {format!r}")
    if image_format not in ("raw", "compressed"):
        raise ConfigError(f"argument 'image_format': expected 'raw' or 'compressed', got {image_format!r}")
    # both checked just above, so they are the literals write_bag declares
    bag_format = cast(Literal["ros1", "ros2-sqlite", "ros2-mcap"], format)
    image_kind = cast(Literal["raw", "compressed"], image_format)
    presets = [presets] if isinstance(presets, str) else list(presets)
    conditions = [conditions] if isinstance(conditions, str) else list(conditions)
    for p in presets:
        preset_spec(p)
    for c in conditions:
        if c not in CONDITIONS:
            raise ConfigError(
                f"argument 'conditions': unknown condition {c!r}; expected one of {', '.join(CONDITIONS)}"
            )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    topics = BagTopics()
    suffix = _BAG_SUFFIX[format]
    written: list[Path] = []
    entries = []
    jobs = [(p, c) for p in presets for c in conditions]
    for preset, condition in tqdm(jobs, desc="synthetic world", unit="pair", disable=not progress):
        pair = make_pair(preset, condition, seed, length_m=length_m)
        ref_path = out / f"{preset}_reference{suffix}"
        if ref_path not in written:
            written.append(
                write_bag(
                    pair.reference,
                    ref_path,
                    format=bag_format,
                    topics=topics,
                    image_format=image_kind,
                    overwrite=overwrite,
                )
            )
        q_path = write_bag(
            pair.query,
            out / f"{preset}_{condition}_query{suffix}",
            format=bag_format,
            topics=topics,
            image_format=image_kind,
            overwrite=overwrite,
        )
        written.append(q_path)
        entries.append(
            {
                "preset": preset,
                "condition": condition,
                "reference": ref_path.name,
                "query": q_path.name,
                "tolerance_m": pair.tolerance_m,
                "route_length_m": pair.reference.metadata["route_length_m"],
            }
        )
    manifest = {
        "format": "vprfuse-synthetic-world/1",
        "seed": int(seed),
        "bag_format": format,
        "image_format": image_format,
        "rate_hz": 10.0,
        "topics": {"image": topics.image, "odom": topics.odom, "gt": topics.gt},
        "pairs": entries,
    }
    with atomic_file(out / "manifest.json") as tmp:
        tmp.write_text(json.dumps(manifest, indent=2))
    return written
