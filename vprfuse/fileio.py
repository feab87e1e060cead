"""Writing files and folders so that they appear whole or not at all: the one place vprfuse writes atomically.

Everything is first written under a temporary sibling name, ``.<name>.vprfuse-<pid>-<random>.tmp``, and renamed
into place only when complete; a failure or an interrupt removes the temporary. The name carries the writing
process's id so that leftovers of a killed process can be recognised.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_dir", "atomic_file", "temp_prefix"]


def temp_prefix(name: str) -> str:
    """Prefix of the temporary siblings of an output called ``name``."""
    return f".{name}.vprfuse-{os.getpid()}-"


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write; it replaces ``path`` only when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=temp_prefix(path.name), suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str], replace: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path`` to fill; it becomes ``path`` only when the block succeeds.

    Parameters
    ----------
    path : path-like
        The folder to create.
    replace : bool
        Replace an existing ``path`` once the new folder is complete; otherwise an existing ``path`` raises
        ``FileExistsError`` at the rename.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(out.name), suffix=".tmp", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            if not replace:
                raise FileExistsError(f"{out}: already exists")
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
