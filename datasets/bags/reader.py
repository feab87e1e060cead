"""Opening bags: storage detection, AnyReader with a default typestore, topics checked by name and type.

Every bag is read through :class:`rosbags.highlevel.AnyReader` with a default typestore (ROS2 bags recorded by ROS
carry no type definitions); every rosbags failure becomes one error line naming the file.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from vprfuse.datasets.bags.damage import UncheckedCountWarning
from vprfuse.errors import BagError, ConfigError

__all__ = [
    "BagMessage",
    "OpenBag",
    "one_line",
    "open_bag",
    "resolve_topic",
    "storage_of",
    "typestore",
]


@lru_cache(maxsize=2)
def typestore(ros1: bool) -> Any:
    """The default rosbags typestore: ROS1 Noetic or ROS2 Humble message definitions."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def one_line(exc: BaseException) -> str:
    """``Type: message`` of an exception on one line."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def storage_of(path: Path) -> str:
    """The storage format of a bag path, one of ``FORMATS``, by its suffix or folder contents."""
    if path.is_dir():
        if any(path.glob("*.mcap")):
            return "ros2-mcap"
        return "ros2-sqlite"
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap":
        return "ros2-mcap"
    if path.suffix == ".db3":
        return "ros2-sqlite"
    raise BagError(
        f"{path}: unrecognised bag; expected a ROS1 '.bag' file, a ROS2 bag folder (metadata.yaml) "
        f"or a ROS2 '.db3'/'.mcap' file"
    )


@dataclass(frozen=True)
class OpenBag:
    """An open bag: the rosbags reader, the path as given and the storage format."""

    reader: Any
    path: Path
    storage: str


@contextmanager
def open_bag(path: str | os.PathLike[str]) -> Iterator[OpenBag]:
    """Open a bag with AnyReader; every rosbags failure becomes one error naming the file."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: bag not found")
    storage = storage_of(p)
    if p.is_dir() and not (p / "metadata.yaml").exists():
        ros1 = sorted(f.name for f in p.glob("*.bag") if f.is_file())
        if ros1:
            shown = ", ".join(ros1[:5]) + (f" and {len(ros1) - 5} more" if len(ros1) > 5 else "")
            raise BagError(
                f"{p}: a folder of {len(ros1)} ROS1 bag file(s) ({shown}), not a ROS2 bag folder; give one .bag "
                "file (each ROS1 bag is read on its own)"
            )
        raise BagError(f"{p}: not a ROS2 bag folder; expected a 'metadata.yaml' in it")
    folder = _folder_of(p)
    if folder is not None:
        p = folder  # the folder's metadata.yaml holds the counts a damaged file is checked against
    elif storage == "ros2-sqlite" and not p.is_dir():
        warnings.warn(
            f"{p}: a ROS2 .db3 read without its folder's metadata.yaml; messages lost from it cannot be counted (its "
            "own row count shrinks with them); read the bag folder to have them counted",
            UncheckedCountWarning,
            stacklevel=3,
        )
    try:
        reader = AnyReader([p], default_typestore=typestore(storage == "ros1"))
        reader.open()
    except Exception as exc:  # rosbags, apsw, mcap and OS errors alike
        detail = one_line(exc)
        hint = {
            "ros1": "; a recording cut short loses its index, which `rosbag reindex` rebuilds",
            "ros2-mcap": "; a recording cut short loses its summary, which `mcap recover` rebuilds",
        }.get(storage, "")
        raise BagError(
            f"{p}: cannot open bag ({detail}); expected an intact bag, truncated or corrupt?{hint}"
        ) from None
    try:
        yield OpenBag(reader, p, storage)
    finally:
        try:
            reader.close()
        except Exception:  # closing a half-read corrupt bag must not mask the real error
            pass


def _folder_of(path: Path) -> Path | None:
    """The ROS2 bag folder whose ``metadata.yaml`` lists ``path`` as its only storage file, or None.

    A ``.db3`` or ``.mcap`` file given on its own would be checked against its own records only (a sqlite file's
    row count shrinks with the rows lost); its folder's ``metadata.yaml`` still says how many there were.
    """
    path = path.resolve()  # a link to the file: its folder is the target's
    if path.is_dir() or path.suffix not in (".db3", ".mcap") or not (path.parent / "metadata.yaml").is_file():
        return None
    from rosbags.rosbag2 import Reader

    try:
        with Reader(path.parent) as folder:
            files = [Path(f.path) for f in getattr(folder.storage, "storages", [])]
    except Exception:  # noqa: BLE001 - an unreadable folder record: read the file as given
        return None
    same = len(files) == 1 and files[0].exists() and os.path.samefile(files[0], path)
    return path.parent if same else None


def _topic_list(reader: Any) -> str:
    items = sorted({(c.topic, c.msgtype) for c in reader.connections})
    return ", ".join(f"{t} ({m})" for t, m in items) or "none"


def resolve_topic(bag: OpenBag, topic: str, allowed: Sequence[str], role: str) -> list[Any]:
    """The connections of ``topic``, checked to exist and to have one of the ``allowed`` types."""
    return resolve_topics(bag, {role: (topic, allowed)})[role]


def resolve_topics(bag: OpenBag, wanted: Mapping[str, tuple[str, Sequence[str]]]) -> dict[str, list[Any]]:
    """The connections of every ``role: (topic, allowed types)``; every wrong topic is reported in one error, each
    with the bag's closest topic name ("did you mean") and then the bag's topics.

    Raises
    ------
    BagError
        One or more topics missing from the bag or of a type not allowed.
    """
    import difflib

    out: dict[str, list[Any]] = {}
    problems: list[str] = []
    names = sorted({c.topic for c in bag.reader.connections})
    for role, (topic, allowed) in wanted.items():
        if not isinstance(topic, str) or not topic:
            raise ConfigError(f"argument '{role}_topic': expected a topic name, got {topic!r}")
        conns = [c for c in bag.reader.connections if c.topic == topic]
        if not conns:
            typed = [n for n in names if any(c.msgtype in allowed for c in bag.reader.connections if c.topic == n)]
            close = difflib.get_close_matches(topic, typed, n=1, cutoff=0.5) or typed[:1]
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            problems.append(f"{role} topic {topic!r} not in the bag{hint}")
            continue
        types = sorted({c.msgtype for c in conns})
        if any(t not in allowed for t in types):
            problems.append(f"{role} topic {topic!r} has type {', '.join(types)}; expected {' or '.join(allowed)}")
            continue
        out[role] = conns
    if problems:
        raise BagError(f"{bag.path}: {'; '.join(problems)}; the bag's topics: {_topic_list(bag.reader)}")
    return out


@dataclass(frozen=True)
class BagMessage:
    """One deserialised message (:func:`iter_messages`).

    ``recv_ns`` is the bag (receive) time, ``stamp_ns`` the header stamp or ``recv_ns`` where that is zero or
    absent; both integer nanoseconds. ``msg`` is the rosbags message dataclass. ``index`` counts the messages of
    the topic from 0 in the order stored (a message that could not be read keeps its number).
    """

    topic: str
    msgtype: str
    recv_ns: int
    stamp_ns: int
    msg: Any
    index: int = -1
