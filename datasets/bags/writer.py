"""Writing a bag of any format: open a writer by format, add a connection per topic, serialise and write.

:func:`open_writer` is the one place a bag is created: it refuses an existing path unless asked to replace it, and
the bag appears at its path only once it is complete (an error or an interrupt leaves nothing there)::

    with open_writer("result.mcap-folder", "ros2-mcap") as w:
        odom = w.add_topic("/vprfuse/odom", ODOMETRY)
        for i, (ns, pose) in enumerate(zip(stamps_ns, poses)):
            w.write(odom, ns, w.build.odometry(i, ns, "map", pose))
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from vprfuse.datasets.bags.builders import MessageBuilder
from vprfuse.datasets.bags.msgtypes import FORMATS
from vprfuse.errors import ConfigError
from vprfuse.fileio import atomic_dir, atomic_file

__all__ = ["BagWriter", "check_bag_path", "open_writer"]


class BagWriter:
    """An open rosbags writer with the format's message builder (``build``)."""

    def __init__(self, writer: Any, format: str) -> None:
        self.format = format
        self.build = MessageBuilder(format == "ros1")
        self._writer = writer
        self._types: dict[int, str] = {}

    def add_topic(self, topic: str, msgtype: str) -> Any:
        """A connection for ``topic`` with type ``msgtype`` (ROS2-style name, e.g. ``nav_msgs/msg/Odometry``)."""
        conn = self._writer.add_connection(topic, msgtype, typestore=self.build.typestore)
        self._types[id(conn)] = msgtype
        return conn

    def write(self, conn: Any, time_ns: int, msg: Any) -> None:
        """Serialise ``msg`` and write it on ``conn`` at receive time ``time_ns`` (integer nanoseconds)."""
        self._writer.write(conn, int(time_ns), self.build.serialize(msg, self._types[id(conn)]))


def check_bag_path(path: str | os.PathLike[str], format: str, overwrite: bool = False) -> Path:
    """``path`` checked to suit ``format`` (a ``.bag`` file for ROS1, a folder for ROS2) and to be free."""
    if format not in FORMATS:
        raise ConfigError(f"argument 'format': expected one of {', '.join(FORMATS)}, got {format!r}")
    p = Path(path)
    if format == "ros1" and p.suffix != ".bag":
        raise ConfigError(f"{p}: a ROS1 bag needs a '.bag' file name (readers tell ROS1 from ROS2 by it)")
    if format != "ros1" and p.suffix == ".bag":
        raise ConfigError(f"{p}: a ROS2 bag is a folder; expected a name not ending in '.bag'")
    if (p.exists() or p.is_symlink()) and not overwrite:
        raise ConfigError(f"{p}: already exists; pass overwrite=True to replace it")
    return p


@contextmanager
def open_writer(path: str | os.PathLike[str], format: str = "ros1", overwrite: bool = False) -> Iterator[BagWriter]:
    """Write a new bag at ``path``; it appears there only when the block completes.

    Parameters
    ----------
    path : path-like
        ``.bag`` file for ``"ros1"``; a folder (not ending in ``.bag``) for ``"ros2-sqlite"`` / ``"ros2-mcap"``.
    format : {"ros1", "ros2-sqlite", "ros2-mcap"}
    overwrite : bool
        Replace an existing ``path`` (once the new bag is complete); otherwise an existing path is an error.

    Yields
    ------
    BagWriter
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    p = check_bag_path(path, format, overwrite)
    if format == "ros1":
        with atomic_file(p) as tmp:
            tmp.unlink()  # rosbags creates the file itself
            with Writer1(tmp) as writer:
                yield BagWriter(writer, format)
        return
    plugin = StoragePlugin.MCAP if format == "ros2-mcap" else StoragePlugin.SQLITE3
    with atomic_dir(p, replace=overwrite) as tmp:
        # rosbags names the storage file after the bag folder: write the bag as tmp/<name>, then lift its files
        # into tmp, which becomes <name>
        staged = tmp / p.name
        with Writer2(staged, version=9, storage_plugin=plugin) as writer:
            yield BagWriter(writer, format)
        for f in staged.iterdir():
            f.rename(tmp / f.name)
        staged.rmdir()
