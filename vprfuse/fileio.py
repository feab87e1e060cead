"""Writing files and folders so that they appear whole or not at all: the one place vprfuse writes atomically.

Everything is first written under a temporary sibling, ``.<name>.vprfuse-<pid>-<host>-<random>.tmp`` (a folder;
a file is written inside it under its own name), and renamed into place only when complete; a failure or an
interrupt removes the temporary. The name carries the writing process's id and a tag of its host, so that the
next write into the same folder sweeps the leftovers of a process that is gone (and never anything else).

Every output folder of the command line holds a marker, :data:`MARKER`, and only a folder holding one is replaced
there. No folder is ever replaced that is the working directory, the home directory, ``/`` or one of their
parents. Old and new are exchanged in one rename (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere two renames with
the interrupt signals held back), so the path always holds one complete output, and the old one is removed only
after the swap. Outputs get the modes the umask allows (``mkdtemp``/``mkstemp`` would leave them 0700/0600).

One module, over 500 lines, because it is the one place vprfuse writes: atomic writes, locks and output markers
depend on each other.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
import tokenize
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from vprfuse.errors import ConfigError

__all__ = [
    "INTERRUPT_SIGNALS",
    "LOCK",
    "MARKER",
    "NPZ_ERRORS",
    "atomic_dir",
    "atomic_file",
    "check_name",
    "check_replaceable_dir",
    "check_writable",
    "cleanup",
    "commit_mark",
    "committed",
    "folder_lock",
    "foreign_files",
    "is_output_dir",
    "marker_info",
    "not_output_reason",
    "npz_problem",
    "protected_reason",
    "set_command",
    "sweep_stale",
    "temp_prefix",
    "write_marker",
]

#: Marker file written into every output folder; only folders holding one are ever replaced.
MARKER = ".vprfuse-output.json"
#: Lock file of a folder being written in place (a sweep): it holds the writer's pid and host.
LOCK = ".vprfuse-lock.json"
#: Bytes of the output name kept in a temporary's name (so that the temporary stays within NAME_MAX).
_NAME_BYTES = 180
_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]
_TEMP_RE = re.compile(r"^\..*\.vprfuse-(?P<pid>[0-9]+)-(?P<host>[0-9a-f]{6})-[a-z0-9_]+\.tmp$", re.DOTALL)
#: The signals vprfuse treats as an interrupt (Ctrl-C, ``kill``/``timeout``/systemd, a closed terminal), where the
#: platform has them.
INTERRUPT_SIGNALS = tuple(getattr(signal, s) for s in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, s))

_live: set[Path] = set()  # temporaries of this process not yet removed
_committed: list[Path] = []  # outputs this process put in place
_command: list[str | None] = [None]  # the subcommand this process runs, recorded in every marker it writes


def set_command(name: str | None) -> None:
    """Record the subcommand (``"compare"``, ``"sweep"``, ...) this process runs: its markers name it, and a folder
    another subcommand wrote is not replaced (a ``sweep --force`` must not mix its files into a ``compare`` folder)."""
    _command[0] = name


def temp_prefix(name: str) -> str:
    """Prefix of the temporary siblings of an output called ``name`` (owner pid and host tag included)."""
    short = os.fsencode(name)[:_NAME_BYTES].decode(errors="ignore")
    return f".{short}.vprfuse-{os.getpid()}-{_HOST}-"


def _umask() -> int:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # no /proc: read it by setting it (and put it back at once)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    if pid <= 0:
        return True  # not a pid we could have written; keep it
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return True
    return True


def sweep_stale(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries in ``folder`` left by vprfuse processes of this host that are gone.

    Only names of the form written by :func:`temp_prefix` whose pid is no longer running are touched; symbolic
    links never. Returns the removed paths.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        m = _TEMP_RE.match(e.name)
        if m is None or m["host"] != _HOST or _alive(int(m["pid"])) or e.is_symlink():
            continue
        try:
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(e.path)
            else:
                os.unlink(e.path)
            removed.append(Path(e.path))
        except OSError:  # another sweeper got there first, or not ours to remove
            pass
    return removed


def cleanup() -> None:
    """Remove every temporary this process still holds (after an interrupt that cut a clean-up short)."""
    for p in list(_live):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        elif p.exists():
            with contextlib.suppress(OSError):
                p.unlink()
        _live.discard(p)


def commit_mark() -> int:
    """A mark to pass to :func:`committed` as ``since``: outputs put in place from now on."""
    return len(_committed)


def committed(path: str | os.PathLike[str], since: int = 0) -> bool:
    """Whether this process has put a complete output at ``path`` (after the :func:`commit_mark` ``since``)."""
    p = Path(os.path.abspath(path))
    return any(Path(os.path.abspath(c)) == p for c in _committed[since:])


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _new_temp_dir(parent: Path, name: str) -> Path:
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(name), suffix=".tmp", dir=parent))
    _live.add(tmp)
    return tmp


def _drop(tmp: Path) -> None:
    shutil.rmtree(tmp, ignore_errors=True)
    _live.discard(tmp)


# ---------------------------------------------------------------------------------------------------------------
# checks made before any work
def _name_max(folder: Path) -> int:
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):
        return 255


def _existing_ancestor(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_name(path: str | os.PathLike[str]) -> Path:
    """Raise :class:`~vprfuse.errors.ConfigError` when a name in ``path`` is longer than the file system allows."""
    out = Path(path)
    limit = _name_max(_existing_ancestor(out.absolute().parent))
    name = os.fsencode(out.name)
    if len(name) > limit:
        raise ConfigError(f"{str(out)[:60]}...: output name is {len(name)} bytes long; names are limited to {limit}")
    for part in out.parent.parts:
        if len(os.fsencode(part)) > limit:
            raise ConfigError(f"{out}: folder name {part[:40]!r}... is longer than {limit} bytes")
    return out


def check_writable(path: str | os.PathLike[str]) -> Path:
    """Raise :class:`~vprfuse.errors.ConfigError` unless an output can be created at ``path``.

    Checks the names (:func:`check_name`) and that the parent folder (or its nearest existing ancestor, where
    folders will be created) is a folder this process can create entries in, by creating and removing a
    temporary there: a real test, right for read-only file systems, ACLs and root alike.
    """
    out = check_name(path)
    anchor = _existing_ancestor(out.absolute().parent)
    if not anchor.is_dir():
        raise ConfigError(f"{out}: {anchor} is not a folder")
    try:
        probe = tempfile.mkdtemp(prefix=temp_prefix(out.name), suffix=".tmp", dir=anchor)
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ConfigError(f"{out}: cannot write in {anchor} ({why}); choose another --out") from None
    os.rmdir(probe)
    return out


def protected_reason(path: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]] = ()) -> str | None:
    """Why ``path`` must never be replaced, or None.

    It is protected when it is (or holds) the working directory, the home directory or the file-system root, or
    is (or holds) one of ``inputs``.
    """
    p = Path(os.path.realpath(path))
    if p == Path(p.anchor):
        return "is the file-system root"
    with contextlib.suppress(OSError):  # a working directory that was removed protects nothing
        here = Path.cwd().resolve()
        if here == p:
            return "is the working directory"
        if here.is_relative_to(p):
            return f"holds the working directory {here}"
    with contextlib.suppress(RuntimeError, KeyError):
        home = Path.home().resolve()
        if home == p:
            return "is the home directory"
        if home.is_relative_to(p):
            return f"holds the home directory {home}"
    for i in inputs:
        ip = Path(os.path.realpath(i))
        if ip == p:
            return f"is an input of this run ({i})"
        if ip.is_relative_to(p):
            return f"holds an input of this run ({i})"
    return None


#: What numpy raises for a file that is no readable .npz/.npy archive (truncated, corrupt, another format; a damaged
#: .npy header fails in numpy's header parser as a tokenizer or syntax error).
NPZ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, SyntaxError, tokenize.TokenError)


def npz_problem(exc: BaseException) -> str:
    """Why numpy (``allow_pickle=False``) could not read a ``.npz``/``.npy`` file, on one line for the user."""
    text = " ".join(str(exc).split())
    if isinstance(exc, zipfile.BadZipFile):
        return f"not a whole .npz archive: truncated or corrupt? ({text})"
    if "allow_pickle" in text or "pickled" in text:
        return "not an array file (numpy would have to unpickle it, which vprfuse never does)"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def is_output_dir(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a folder (not a link) that vprfuse wrote: it holds a readable :data:`MARKER`."""
    return not_output_reason(path) is None


def not_output_reason(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` is not a folder vprfuse wrote (a link, no folder, its :data:`MARKER` missing, linked or not
    vprfuse's), or None."""
    p = Path(path)
    if p.is_symlink() or not p.is_dir():
        return "is not a folder"
    why = f"its {MARKER} is not vprfuse's" if os.path.lexists(p / MARKER) else f"no {MARKER} in it"
    if (p / MARKER).is_symlink():  # a linked marker is another folder's
        return why
    try:
        meta = json.loads((p / MARKER).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return why
    return None if isinstance(meta, dict) and meta.get("tool") == "vprfuse" else why


def marker_info(path: str | os.PathLike[str]) -> dict:
    """What the :data:`MARKER` in ``path`` records (empty where it is missing or unreadable)."""
    p = Path(path)
    try:
        meta = json.loads((p / MARKER).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _tree(folder: Path) -> list[str]:
    """Every file and link under ``folder`` as a sorted relative POSIX path, the marker and the lock left out."""
    out = []
    for root, dirs, files in os.walk(folder):
        base = Path(root).relative_to(folder)
        for name in files + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            rel = (base / name).as_posix()
            if rel not in (MARKER, LOCK):
                out.append(rel)
    return sorted(out)


def foreign_files(path: str | os.PathLike[str]) -> list[str] | None:
    """Files inside the output folder ``path`` that vprfuse did not write (not in its marker's ``files``), sorted;
    None where the marker lists no files (written by an older release, or a run that did not finish)."""
    p = Path(path)
    listed = marker_info(p).get("files")
    if not isinstance(listed, list):
        return None
    known = set(listed)
    # temporaries of vprfuse's own writes are swept, not the user's
    return [f for f in _tree(p) if f not in known and not any(_TEMP_RE.match(part) for part in f.split("/"))]


def _short_list(names: list[str], limit: int = 5) -> str:
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_replaceable_dir(
    path: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]] = (), need_marker: bool = True
) -> None:
    """Raise :class:`~vprfuse.errors.ConfigError` unless the existing folder ``path`` may be replaced.

    Never a protected path (:func:`protected_reason`), a link or a file; with ``need_marker`` only a folder that
    holds :data:`MARKER`.
    """
    p = Path(path)
    reason = protected_reason(p, inputs)
    if reason is None and p.is_symlink():
        reason = "is a symbolic link"
    elif reason is None and not p.is_dir():
        reason = "is a file, not an output folder"
    elif reason is None and need_marker and not is_output_dir(p):
        reason = f"was not written by vprfuse ({not_output_reason(p)})"
    elif reason is None and need_marker:
        wrote, now = marker_info(p).get("subcommand"), _command[0]
        foreign = foreign_files(p)
        if wrote and now and wrote != now:
            reason = f"was written by 'vprfuse {wrote}', not 'vprfuse {now}'"
        elif foreign:
            reason = (
                f"holds {len(foreign)} file(s) vprfuse did not write ({_short_list(foreign)}), which replacing it "
                "would delete; move them out first"
            )
    if reason:
        raise ConfigError(f"{p}: {reason}; --force replaces only an output folder vprfuse wrote; choose another --out")


# ---------------------------------------------------------------------------------------------------------------
# writing
@contextlib.contextmanager
def atomic_file(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path to write; it replaces ``path`` only when the block succeeds.

    The yielded path is an empty file with ``path``'s name (so writers that look at the suffix behave) inside a
    private temporary folder beside ``path``; a writer may also remove it and create it anew. Anything else
    written in that folder, and the folder, is removed afterwards.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path.parent)
    tmpdir = _new_temp_dir(path.parent, path.name)
    tmp = tmpdir / path.name
    try:
        os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"{path}: the writer produced no file")
        os.chmod(tmp, 0o666 & ~_umask())  # writers using mkstemp leave 0600
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        with _signals_held():
            os.replace(tmp, path)
            _committed.append(path)
        _fsync_dir(path.parent)
    finally:
        _drop(tmpdir)


def write_marker(folder: str | os.PathLike[str], files: bool = False, subcommand: str | None = None) -> None:
    """Write :data:`MARKER` into ``folder``: vprfuse wrote it, and may replace or continue it.

    It records the subcommand (``subcommand``, else the one :func:`set_command` set) and, with ``files``, every
    file now in the folder: what is there later and not listed is the user's (:func:`foreign_files`), never
    deleted.
    """
    from vprfuse import __version__

    meta = {
        "tool": "vprfuse",
        "version": __version__,
        "command": list(sys.argv),
        "subcommand": subcommand or _command[0],
        "pid": os.getpid(),
        "written_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if files:
        meta["files"] = _tree(Path(folder))
    # replaced in one rename: a folder written in place (a sweep) must not lose its marker half-way
    tmp = Path(folder) / f"{temp_prefix(MARKER)}{secrets.token_hex(4)}.tmp"
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    os.replace(tmp, Path(folder) / MARKER)


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike[str]) -> Iterator[None]:
    """Hold :data:`LOCK` in ``folder`` (created if missing) while the block writes there in place.

    A second writer is refused with a :class:`~vprfuse.errors.ConfigError` naming the first one's pid; the lock of
    a process that is gone (killed) is taken over.
    """
    p = Path(folder)
    p.mkdir(parents=True, exist_ok=True)
    lock = p / LOCK
    me = json.dumps({"pid": os.getpid(), "host": _HOST}).encode()
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:
            try:
                held = json.loads(lock.read_text())
                pid, host = int(held["pid"]), str(held["host"])
            except (OSError, ValueError, KeyError, TypeError):
                pid, host = 0, _HOST  # being written this instant, or damaged: treated as held
            if host == _HOST and pid > 0 and not _alive(pid):
                with contextlib.suppress(FileNotFoundError):
                    lock.unlink()  # a killed writer's: taken over
                continue
            who = f"process {pid}" + ("" if host == _HOST else " on another host")
            raise ConfigError(
                f"{p}: another vprfuse run ({who}) is writing this folder (its lock {LOCK}); wait for it to end, "
                "or choose another --out"
            ) from None
        with os.fdopen(fd, "wb") as fh:
            fh.write(me)
        break
    else:
        raise ConfigError(f"{p}: cannot take the lock {LOCK}; choose another --out")
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            if lock.read_bytes() == me:
                lock.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str], replace: bool = False, marker: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path`` to fill; it becomes ``path`` only when the block succeeds.

    Parameters
    ----------
    path : path-like
        The folder to create.
    replace : bool
        Replace an existing ``path`` once the new folder is complete, if :func:`check_replaceable_dir` allows;
        otherwise an existing ``path`` raises ``FileExistsError`` and is left untouched.
    marker : bool
        Write :data:`MARKER` into the folder, and replace only a folder that holds one: every output folder of
        the command line does (a folder of a fixed format, such as a ROS 2 bag, does not).
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(out.parent)
    if os.path.lexists(out) and replace:
        check_replaceable_dir(out, need_marker=marker)  # before the work, not only at the swap
    tmp = _new_temp_dir(out.parent, out.name)
    aside = None
    try:
        yield tmp
        if marker:
            write_marker(tmp, files=True)
        os.chmod(tmp, 0o777 & ~_umask())
        _fsync_dir(tmp)
        if os.path.lexists(out):
            if not replace:
                raise FileExistsError(f"{out}: already exists")
            check_replaceable_dir(out, need_marker=marker)
            with _signals_held():  # an interrupt lands after the swap and its bookkeeping, never between
                aside = _swap(tmp, out)  # the old output now lies at ``aside``
        else:
            with _signals_held():
                try:
                    os.rename(tmp, out)
                except OSError as exc:
                    if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
                        raise FileExistsError(f"{out}: appeared while this output was being written") from None
                    raise
                _committed.append(out)
        _fsync_dir(out.parent)
    finally:
        _drop(tmp)
        if aside is not None:
            _drop(aside)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths (Linux renameat2 RENAME_EXCHANGE); False where the system cannot."""
    fn = _renameat2()
    if fn is None:
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _renameat2():
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def _swap(new: Path, out: Path) -> Path:
    """Put the complete folder ``new`` at ``out``; return where the old ``out`` now lies (to be removed).

    Called with the interrupt signals held (:func:`_signals_held`): the fallback's two renames are not separable.
    """
    if _exchange(new, out):
        _committed.append(out)
        return new
    aside = out.parent / f"{temp_prefix(out.name)}old{secrets.token_hex(4)}.tmp"
    os.rename(out, aside)
    _live.add(aside)
    try:
        os.rename(new, out)
    except BaseException:
        os.rename(aside, out)  # put the old output back
        _live.discard(aside)
        raise
    _committed.append(out)
    return aside


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT/SIGTERM/SIGHUP back for a few system calls that must not be separated; deliver them after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    previous = {}
    for s in INTERRUPT_SIGNALS:
        previous[s] = signal.signal(s, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)
        for s in dict.fromkeys(pending):
            signal.raise_signal(s)
