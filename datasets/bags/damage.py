"""Damaged logs are loud: what a bag's own records say it holds, and where reading fell short of it.

A bag says how many messages each topic has in several places, which rosbags parses on opening: the ROS1 index
(one entry per message) and chunk infos (counts per chunk), a ROS2 folder's ``metadata.yaml``, an mcap file's
summary statistics or chunk indexes, and a sqlite3 database's row count. Reading fewer messages than the largest
of these counts means records were lost (a truncated file, random bytes in a chunk); the message says how many
were expected and read and where the loss starts: the byte offset of the first chunk short of messages where the
format has chunks (ROS1, mcap), else the receive time after which messages are missing.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vprfuse.datasets.bags.stamps import NS

__all__ = [
    "BagWarning",
    "Block",
    "Expected",
    "PartialRead",
    "PartialReadWarning",
    "UncheckedCountWarning",
    "expected_counts",
    "index_blocks",
    "shortfall",
]


class BagWarning(UserWarning):
    """A bag was read, but something about its completeness could not be vouched for (the CLI prints one line)."""


class PartialReadWarning(BagWarning):
    """A damaged bag was read in part because the caller allowed it (``allow_partial=True``)."""


class UncheckedCountWarning(BagWarning):
    """A ROS2 ``.db3`` file was read without its folder's ``metadata.yaml``, so lost messages cannot be counted."""


@dataclass(frozen=True)
class Expected:
    """A topic's message count by the bag's own records, and which record says so."""

    count: int
    source: str


@dataclass(frozen=True)
class Block:
    """A chunk of a bag file as its index describes it: byte offset, receive-time span and messages per topic."""

    file: Path
    offset: int
    start_ns: int
    end_ns: int  # inclusive
    counts: dict[str, int]


@dataclass(frozen=True)
class PartialRead:
    """What a partial read kept: one line saying so, and per topic ``(expected, read)`` message counts."""

    message: str
    topics: dict[str, tuple[int, int]] = field(default_factory=dict)

    def as_metadata(self) -> dict[str, Any]:
        """JSON-ready record for a traverse's ``metadata["partial_read"]``."""
        return {
            "message": self.message,
            "topics": {t: {"expected": e, "read": r} for t, (e, r) in sorted(self.topics.items())},
        }


def _sum_by_topic(conns: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in conns:
        out[c.topic] = out.get(c.topic, 0) + int(c.msgcount)
    return out


def _storage_label(storage: Any) -> str:
    name = type(storage).__name__.lower()
    return "mcap summary" if "mcap" in name else "database row count" if "sqlite" in name else "storage index"


def _count_sources(bag: Any) -> list[tuple[str, dict[str, int]]]:
    """(label, topic -> count) from every record rosbags parsed; a source rosbags does not expose is skipped."""
    reader = bag.reader
    if bag.storage == "ros1":
        top = "index"
    elif bag.path.is_dir():
        top = "metadata.yaml"
    else:
        top = "mcap summary" if bag.path.suffix == ".mcap" else "database row count"
    sources = [(top, _sum_by_topic(reader.connections))]
    for sub in getattr(reader, "readers", []):
        if bag.storage == "ros1":
            try:
                sources.append(("chunk info", {t: int(i.msgcount) for t, i in sub.topics.items()}))
            except Exception:  # noqa: S112 - a reader without chunk infos gives no second count
                continue
        else:
            for storage in getattr(getattr(sub, "storage", None), "storages", []):  # the files of a ROS2 folder
                sources.append((_storage_label(storage), _sum_by_topic(getattr(storage, "connections", []))))
    return sources


def expected_counts(bag: Any) -> dict[str, Expected]:
    """Per topic, the largest message count any of the bag's own records gives (see the module docstring)."""
    out: dict[str, Expected] = {}
    for label, counts in _count_sources(bag):
        for topic, n in counts.items():
            if topic not in out or n > out[topic].count:
                out[topic] = Expected(n, label)
    return out


def index_blocks(bag: Any) -> list[Block]:
    """The chunks of the bag's files in file order, from the ROS1 chunk infos or the mcap chunk indexes."""
    blocks: list[Block] = []
    for sub in getattr(bag.reader, "readers", []):
        if bag.storage == "ros1":
            topic_of = {c.id: c.topic for c in getattr(sub, "connections", [])}
            for ci in getattr(sub, "chunk_infos", []):
                counts = _by_topic(ci.connection_counts, topic_of)
                blocks.append(Block(Path(sub.path), int(ci.pos), int(ci.start_time), int(ci.end_time) - 1, counts))
            continue
        storage = getattr(sub, "storage", None)
        for st in getattr(storage, "storages", [storage]):
            topic_of = {c.id: c.topic for c in getattr(st, "connections", [])}
            for ch in getattr(st, "chunks", []):
                counts = _by_topic(ch.channel_count, topic_of)
                start, end = int(ch.message_start_time), int(ch.message_end_time)
                blocks.append(Block(Path(st.path), int(ch.chunk_start_offset), start, end, counts))
    return sorted(blocks, key=lambda b: (str(b.file), b.offset))


def _by_topic(counts: dict[int, int], topic_of: dict[int, str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for cid, n in counts.items():
        if cid in topic_of:
            out[topic_of[cid]] = out.get(topic_of[cid], 0) + int(n)
    return out


def _where(topic: str, recv_ns: list[int], blocks: list[Block]) -> str:
    """Where the messages of ``topic`` start to be missing: a chunk's byte offset, else a receive time."""
    for b in blocks:
        want = b.counts.get(topic, 0)
        lo, hi = bisect.bisect_left(recv_ns, b.start_ns), bisect.bisect_right(recv_ns, b.end_ns)
        if want and hi - lo < want:
            last = f"the last one read received at {recv_ns[hi - 1] / NS:.3f} s" if hi > lo else "none read"
            return (
                f"the loss starts in the chunk at byte {b.offset} of {b.file.name} (holding {want} of them, received "
                f"{b.start_ns / NS:.3f}-{b.end_ns / NS:.3f} s; {last})"
            )
    if not recv_ns:
        return "none could be read"
    t = np.asarray(recv_ns, dtype=np.int64)
    gaps = np.diff(t)
    if len(gaps) >= 2:
        big = np.flatnonzero(gaps > 3 * max(int(np.median(gaps)), 1))
        if len(big):
            i = int(big[0])
            return (
                f"messages are missing after message {i} (received {t[i] / NS:.3f} s; the next one read came "
                f"{gaps[i] / NS:.3f} s later)"
            )
        # no gap stands out: the losses are spread through the log (single messages here and there) or at its end
        return (
            f"no gap in the receive times stands out (none over 3 x the median step), so messages are missing here "
            f"and there or after message {len(t) - 1} (received {t[-1] / NS:.3f} s), the last one read"
        )
    return f"messages are missing after message {len(t) - 1} (received {t[-1] / NS:.3f} s), the last one read"


def shortfall(
    path: Path, expected: dict[str, Expected], read: dict[str, list[int]], blocks: list[Block]
) -> tuple[str, dict[str, tuple[int, int]]] | None:
    """One line on the topics that read fewer messages than the bag records, and their (expected, read) counts.

    Parameters
    ----------
    path : Path
        The bag, for the message.
    expected : dict of str to Expected
        :func:`expected_counts` for the topics that were read.
    read : dict of str to list of int
        Receive times (ns, ascending) of the messages read per topic.
    blocks : list of Block
        :func:`index_blocks`.

    Returns
    -------
    (str, dict) or None
        None when every topic read at least what the bag records.
    """
    short = {t: (e.count, len(read.get(t, []))) for t, e in expected.items() if len(read.get(t, [])) < e.count}
    if not short:
        return None
    worst = min(short, key=lambda t: (short[t][1] - short[t][0], t))  # the largest loss, then by name
    e, r = short[worst]
    text = (
        f"{path}: bag is truncated or corrupt: topic {worst!r} has {e} messages by the bag's {expected[worst].source} "
        f"but {r} could be read; {_where(worst, read.get(worst, []), blocks)}"
    )
    others = [f"{t!r} {r2} of {e2}" for t, (e2, r2) in sorted(short.items()) if t != worst]
    if others:
        text += f" (also short: {', '.join(others)})"
    return text, short
