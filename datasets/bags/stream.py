"""The one pass over a bag's messages every reader makes: counted per topic, checked against the bag's records.

A reader error part-way (rosbags raises its own errors on a corrupt chunk or page), a message that does not
deserialise, a message on a connection that was not asked for, or fewer messages than the bag's index or summary
records: each is a :class:`~vprfuse.errors.BagError` naming the file and where the damage is, unless the caller
allows a partial read. Then the stream keeps what could be read, skips what could not, and at the end issues a
:class:`~vprfuse.datasets.bags.damage.PartialReadWarning` and sets :attr:`MessageStream.partial`.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

from tqdm import tqdm

from vprfuse.datasets.bags.damage import PartialRead, PartialReadWarning, expected_counts, index_blocks, shortfall
from vprfuse.datasets.bags.reader import BagMessage, OpenBag, one_line, open_bag, resolve_topic
from vprfuse.datasets.bags.stamps import NS, header_stamp_ns
from vprfuse.errors import BagError

__all__ = ["MessageStream", "iter_messages"]


class MessageStream:
    """Iterate the messages of ``conns`` in receive-time order as :class:`BagMessage` (``index``: within its topic).

    Parameters
    ----------
    bag : OpenBag
    conns : list
        rosbags connections to read.
    allow_partial : bool
        Keep what can be read of a damaged bag (see the module docstring) instead of raising.
    deserialize : bool
        Deserialise each message (else ``msg`` is None and ``stamp_ns`` the receive time).
    progress : str or None
        A tqdm bar with this description; None for no bar.
    """

    def __init__(
        self,
        bag: OpenBag,
        conns: list[Any],
        allow_partial: bool = False,
        deserialize: bool = True,
        progress: str | None = None,
    ) -> None:
        self.bag = bag
        self.conns = conns
        self.allow_partial = allow_partial
        self.deserialize = deserialize
        self.progress = progress
        self.topics = sorted({c.topic for c in conns})
        self.recv_ns: dict[str, list[int]] = {t: [] for t in self.topics}
        self.seen: dict[str, int] = dict.fromkeys(self.topics, 0)
        self.problems: list[str] = []
        self.partial: PartialRead | None = None

    @property
    def counts(self) -> dict[str, int]:
        """Messages read per topic."""
        return {t: len(v) for t, v in self.recv_ns.items()}

    def _damaged(self, text: str) -> None:
        """A damage the caller may allow: raise, or remember it."""
        if not self.allow_partial:
            raise BagError(text)
        self.problems.append(text)

    def __iter__(self) -> Iterator[BagMessage]:
        total = sum(int(c.msgcount) for c in self.conns)
        with tqdm(total=total, disable=self.progress is None, desc=self.progress, unit="msg") as bar:
            yield from self._messages(bar)
        self._finish()

    def _resume_after(self, last_ns: int | None) -> int | None:
        """Where to read on after an unreadable record: past the chunk holding it (None: no chunk index to go by)."""
        after = -1 if last_ns is None else last_ns
        ends = sorted(b.end_ns for b in index_blocks(self.bag) if b.end_ns > after)
        return ends[0] + 1 if ends else None

    def _messages(self, bar: tqdm) -> Iterator[BagMessage]:
        if not self.conns:
            return
        p = self.bag.path
        gen = self.bag.reader.messages(connections=self.conns)
        last_ns: int | None = None
        while True:
            try:
                conn, recv, raw = next(gen)
            except StopIteration:
                return
            except Exception as exc:  # rosbags, apsw, lz4, bz2 and zstd errors alike
                what = "the first message" if last_ns is None else f"messages after receive time {last_ns / NS:.3f} s"
                self._damaged(f"{p}: bag is truncated or corrupt; cannot read {what} ({one_line(exc)})")
                start = self._resume_after(last_ns)  # only reached with allow_partial
                if start is None:
                    return
                gen = self.bag.reader.messages(connections=self.conns, start=start)
                last_ns = start - 1
                continue
            bar.update(1)
            if conn.topic not in self.seen:
                self._damaged(
                    f"{p}: bag is corrupt: a record at receive time {int(recv) / NS:.3f} s claims topic "
                    f"{conn.topic!r}, which was not asked for (a damaged record header)"
                )
                continue
            index = self.seen[conn.topic]
            self.seen[conn.topic] = index + 1
            msg = None
            if self.deserialize:
                try:
                    msg = self.bag.reader.deserialize(raw, conn.msgtype)
                except Exception as exc:
                    self._damaged(
                        f"{p}: topic {conn.topic!r} message {index} cannot be deserialised as {conn.msgtype} "
                        f"({one_line(exc)}); the bag is corrupt"
                    )
                    continue
            last_ns = int(recv)
            self.recv_ns[conn.topic].append(last_ns)
            stamp = header_stamp_ns(msg, recv) if msg is not None else last_ns
            yield BagMessage(conn.topic, conn.msgtype, last_ns, stamp, msg, index)

    def _finish(self) -> None:
        """After the last message: compare with the bag's records; raise or record the damage."""
        expected = {t: e for t, e in expected_counts(self.bag).items() if t in self.recv_ns}
        short = shortfall(self.bag.path, expected, self.recv_ns, index_blocks(self.bag))
        if short is None and not self.problems:
            return
        counts = {} if short is None else short[1]
        if short is not None and not self.allow_partial:
            raise BagError(short[0])
        lines = ([short[0]] if short is not None else []) + self.problems
        text = lines[0] + (f" (and {len(lines) - 1} more problem(s))" if len(lines) > 1 else "")
        self.partial = PartialRead(f"partial read allowed; {text}", counts)
        warnings.warn(self.partial.message, PartialReadWarning, stacklevel=3)


def iter_messages(
    path: str | os.PathLike[str], topics: Sequence[str] | None = None, allow_partial: bool = False
) -> Iterator[BagMessage]:
    """Deserialised messages of a bag in receive-time order.

    Parameters
    ----------
    path : path-like
        Any bag ``inspect`` reads.
    topics : sequence of str, optional
        Only these topics (each must exist); all topics when omitted.
    allow_partial : bool
        Yield what a damaged bag still holds (with a :class:`PartialReadWarning` at the end) instead of raising
        :class:`~vprfuse.errors.BagError` (module docstring).

    Yields
    ------
    BagMessage
    """
    with open_bag(path) as bag:
        if topics is None:
            conns = list(bag.reader.connections)
        else:
            conns = []
            for t in topics:
                conns += resolve_topic(bag, t, [c.msgtype for c in bag.reader.connections], "requested")
        yield from MessageStream(bag, conns, allow_partial=allow_partial)
