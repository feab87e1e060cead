"""What is in a bag: topics with types, counts and rates (:func:`inspect`), and which topics a traverse needs."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from vprfuse.datasets.bags.damage import expected_counts
from vprfuse.datasets.bags.msgtypes import (
    DESCRIPTOR_TYPES,
    GT_TYPES,
    IMAGE,
    IMAGE_TYPES,
    NAVSATFIX,
    ODOM_TYPES,
    ODOMETRY,
)
from vprfuse.datasets.bags.reader import open_bag
from vprfuse.datasets.bags.stream import MessageStream

__all__ = ["BagInfo", "TopicInfo", "inspect"]

_GT_WORDS = (
    "ground_truth",
    "groundtruth",
    "gt",
    "true",
    "truth",
    "global",
    "gps",
    "gnss",
    "fix",
    "amcl",
    "map",
    "mocap",
    "vicon",
    "optitrack",
    "localization",
    "localisation",
    "slam",
)


def _has_word(name: str, words: Sequence[str]) -> float:
    """1.0 where a topic name has one of ``words`` as a ``/``/``_`` part (words over 3 letters: anywhere), else 0."""
    parts = [s for s in name.lower().replace("-", "_").replace("/", "_").split("_") if s]
    joined = name.lower()
    return 1.0 if any(w in parts or (len(w) > 3 and w in joined) for w in words) else 0.0


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: type, message count and receive-time rate.

    Attributes
    ----------
    name, msgtype : str
        Topic name and ROS2-style type name (``nav_msgs/msg/Odometry``).
    count : int
        Messages on the topic.
    rate_hz : float or None
        ``(count - 1) / (last - first)`` over receive times, Hz; ``None`` with fewer than two messages.
    first_s, last_s : float or None
        First and last receive times, s.
    expected : int or None
        Messages the bag's own index or summary records for the topic (more than ``count`` only in a bag read
        with ``allow_partial``).
    """

    name: str
    msgtype: str
    count: int
    rate_hz: float | None
    first_s: float | None
    last_s: float | None
    expected: int | None = None

    @property
    def duration_s(self) -> float:
        """``last_s - first_s``, s (0 for fewer than two messages)."""
        return 0.0 if self.first_s is None or self.last_s is None else self.last_s - self.first_s


@dataclass(frozen=True)
class BagInfo:
    """What :func:`inspect` finds in a bag.

    Attributes
    ----------
    path : Path
        The bag (ROS1 file, ROS2 folder or ROS2 storage file).
    storage : str
        One of :data:`FORMATS`.
    message_count : int
    start_s, end_s, duration_s : float
        Receive times of the first and last message and their difference, s (0 for an empty bag).
    topics : dict[str, TopicInfo]
        By topic name, sorted.
    partial : str or None
        What a partial read (``allow_partial``) could not read; None for an intact bag.
    """

    path: Path
    storage: str
    message_count: int
    start_s: float
    end_s: float
    duration_s: float
    topics: dict[str, TopicInfo]
    partial: str | None = None

    def suggest_topics(self) -> dict[str, str | None]:
        """Propose topics for ``read_traverse`` by message type and name.

        Returns
        -------
        dict
            Keys ``image_topic``, ``odom_topic``, ``gt_topic``, ``descriptor_topic`` (``None`` where nothing fits),
            so that ``read_traverse(path, **info.suggest_topics())`` works. Raw images are preferred to compressed
            ones and depth images avoided; odometry is an ``Odometry`` topic whose name does not look like ground
            truth; ground truth needs a name that looks like it (``ground_truth``, ``gt``, ``true``, ``amcl``,
            ``gps``, ...) or a ``NavSatFix`` type.
        """
        topics = list(self.topics.values())

        def best(cands: list[tuple[float, TopicInfo]]) -> str | None:
            if not cands:
                return None
            return min(cands, key=lambda c: (-c[0], -c[1].count, c[1].name))[1].name

        image = best(
            [
                (
                    (2.0 if t.msgtype == IMAGE else 0.0)
                    + _has_word(t.name, ("image", "camera", "cam", "rgb", "color", "colour"))
                    - 5.0 * _has_word(t.name, ("depth", "disparity", "ir")),
                    t,
                )
                for t in topics
                if t.msgtype in IMAGE_TYPES
            ]
        )
        odom = best(
            [
                (
                    (1.0 if t.msgtype == ODOMETRY else 0.0)
                    + 2.0 * _has_word(t.name, ("odom", "odometry"))
                    - 3.0 * _has_word(t.name, _GT_WORDS),
                    t,
                )
                for t in topics
                if t.msgtype in ODOM_TYPES
            ]
        )
        gt_cands = []
        for t in topics:
            if t.msgtype not in GT_TYPES or t.name == odom:
                continue
            score = 3.0 * _has_word(t.name, _GT_WORDS) + (2.0 if t.msgtype == NAVSATFIX else 0.0)
            if score > 0:
                gt_cands.append((score, t))
        desc = best(
            [
                (_has_word(t.name, ("desc", "descriptor", "descriptors", "vpr", "feature", "features")), t)
                for t in topics
                if t.msgtype in DESCRIPTOR_TYPES
            ]
        )
        return {"image_topic": image, "odom_topic": odom, "gt_topic": best(gt_cands), "descriptor_topic": desc}

    def __str__(self) -> str:
        rows = [("topic", "type", "count", "rate Hz")]
        for t in self.topics.values():
            count = str(t.count) if t.expected is None or t.expected <= t.count else f"{t.count} of {t.expected}"
            rows.append((t.name, t.msgtype, count, "-" if t.rate_hz is None else f"{t.rate_hz:.2f}"))
        w = [max(len(r[i]) for r in rows) for i in range(4)]
        head = (
            f"{self.path}  ({self.storage}, {self.duration_s:.3f} s, {self.message_count} messages, "
            f"{len(self.topics)} topics)"
        )
        lines = [head]
        for r in rows:
            lines.append(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:>{w[2]}}  {r[3]:>{w[3]}}")
        if self.partial:
            lines.append(f"DAMAGED: {self.partial}")
        return "\n".join(lines)


def inspect(path: str | os.PathLike[str], allow_partial: bool = False) -> BagInfo:
    """Summarise a bag: topics with types, counts and rates, duration and storage format.

    Every message is read (not deserialised), so a damaged bag is found here: reading fewer messages than the
    bag's index or summary records, or a read error, is a :class:`~vprfuse.errors.BagError`.

    Parameters
    ----------
    path : path-like
        ROS1 ``.bag``, ROS2 bag folder, or ROS2 ``.db3`` / ``.mcap`` file.
    allow_partial : bool
        Summarise what a damaged bag still holds instead (``BagInfo.partial`` says what is missing).

    Returns
    -------
    BagInfo
        ``print(info)`` gives a table; ``info.suggest_topics()`` proposes topics for ``read_traverse``.
    """
    with open_bag(path) as bag:
        reader = bag.reader
        stream = MessageStream(bag, list(reader.connections), allow_partial=allow_partial, deserialize=False)
        for _ in stream:  # the stream keeps every topic's receive times, in order
            pass
        expected = expected_counts(bag)
        topics: dict[str, TopicInfo] = {}
        for name, info in sorted(reader.topics.items()):
            recv = stream.recv_ns.get(name, [])
            n = len(recv)
            t0, t1 = (recv[0], recv[-1]) if recv else (None, None)
            rate = (n - 1) / ((t1 - t0) / 1e9) if t0 is not None and t1 is not None and n >= 2 and t1 > t0 else None
            topics[name] = TopicInfo(
                name=name,
                msgtype=str(info.msgtype),
                count=n,
                rate_hz=rate,
                first_s=None if t0 is None else t0 / 1e9,
                last_s=None if t1 is None else t1 / 1e9,
                expected=expected[name].count if name in expected else None,
            )
        read = [v for v in stream.recv_ns.values() if v]
        total = sum(stream.counts.values())
        start = min(v[0] for v in read) if read else 0
        end = max(v[-1] for v in read) if read else 0
        return BagInfo(
            path=bag.path,
            storage=bag.storage,
            message_count=total,
            start_s=start / 1e9,
            end_s=end / 1e9,
            duration_s=(end - start) / 1e9,
            topics=topics,
            partial=None if stream.partial is None else stream.partial.message,
        )
