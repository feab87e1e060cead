"""vprfuse.fileio: outputs whole or not at all, --force that only replaces vprfuse's own folders, sweeping, modes."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from vprfuse import fileio
from vprfuse.errors import ConfigError
from vprfuse.fileio import MARKER, atomic_dir, atomic_file


def _tree(p: Path) -> dict[str, str]:
    return {str(f.relative_to(p)): f.read_text() for f in sorted(p.rglob("*")) if f.is_file()}


def _output(path: Path, files: dict[str, str]) -> Path:
    with atomic_dir(path, marker=True) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)
    return path


def test_every_output_folder_has_a_marker_saying_who_wrote_it(tmp_path):
    out = _output(tmp_path / "run", {"a.txt": "1"})
    meta = json.loads((out / MARKER).read_text())
    assert meta["tool"] == "vprfuse" and meta["pid"] == os.getpid() and isinstance(meta["command"], list)
    assert fileio.is_output_dir(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_replace_refuses_a_folder_vprfuse_did_not_write(tmp_path):
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("years of work")
    with pytest.raises(ConfigError, match="not written by vprfuse"), atomic_dir(mine, replace=True, marker=True) as tmp:
        (tmp / "a.txt").write_text("new")
    assert _tree(mine) == {"chapter1.tex": "years of work"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]


def test_replace_refuses_a_link_and_a_file(tmp_path):
    real = _output(tmp_path / "real", {"a.txt": "1"})
    link = tmp_path / "link"
    link.symlink_to(real)
    with pytest.raises(ConfigError, match="symbolic link"):
        fileio.check_replaceable_dir(link)
    f = tmp_path / "f.txt"
    f.write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        fileio.check_replaceable_dir(f)


@pytest.mark.parametrize("where", ["cwd", "parent_of_cwd", "home", "root", "input"])
def test_protected_paths(tmp_path, monkeypatch, where):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    inputs = [work / "data" / "ref.npz"]
    path = {"cwd": Path("."), "parent_of_cwd": tmp_path, "home": tmp_path / "home", "root": Path("/")}.get(
        where, work / "data"
    )
    reason = fileio.protected_reason(path, inputs)
    assert (
        reason
        and {"cwd": "working", "parent_of_cwd": "working", "home": "home", "root": "root"}.get(where, "input") in reason
    )
    assert fileio.protected_reason(tmp_path / "elsewhere", inputs) is None


def _interrupt_at(monkeypatch, fn_name: str, after_calls: int = 0):
    """Make ``fileio.<fn_name>`` raise KeyboardInterrupt (as Ctrl-C would) on its call number ``after_calls``."""
    real = getattr(fileio, fn_name)
    calls = []

    def boom(*a, **k):
        calls.append(a)
        if len(calls) > after_calls:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(fileio, fn_name, boom)


def test_force_interrupted_before_the_swap_keeps_the_old_output_whole(tmp_path, monkeypatch):
    out = _output(tmp_path / "run", {"a.txt": "old", "b.txt": "old"})
    before = _tree(out)
    _interrupt_at(monkeypatch, "_swap")
    with pytest.raises(KeyboardInterrupt), atomic_dir(out, replace=True, marker=True) as tmp:
        (tmp / "c.txt").write_text("new")
    assert _tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_force_interrupted_while_removing_the_old_output_leaves_the_new_one(tmp_path, monkeypatch):
    out = _output(tmp_path / "run", {"a.txt": "old", "b.txt": "old"})
    mark = fileio.commit_mark()
    _interrupt_at(monkeypatch, "_drop", after_calls=0)
    with pytest.raises(KeyboardInterrupt), atomic_dir(out, replace=True, marker=True) as tmp:
        (tmp / "c.txt").write_text("new")
    assert fileio.committed(out, since=mark)
    tree = _tree(out)
    assert tree.pop("c.txt") == "new" and set(tree) == {MARKER}
    monkeypatch.undo()
    fileio.cleanup()  # what the command line does after an interrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_force_without_rename_exchange_holds_signals_between_the_two_renames(tmp_path, monkeypatch):
    """Where renameat2 is missing, a SIGINT between 'old aside' and 'new in' is delivered after both renames."""
    out = _output(tmp_path / "run", {"a.txt": "old"})
    monkeypatch.setattr(fileio, "_exchange", lambda a, b: False)
    real_rename = os.rename
    seen = []

    def rename(src, dst):
        real_rename(src, dst)
        if not seen:  # right after the old output was moved aside
            seen.append(Path(dst).name)
            signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(os, "rename", rename)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt), atomic_dir(out, replace=True, marker=True) as tmp:
            (tmp / "n.txt").write_text("new")
    finally:
        signal.signal(signal.SIGINT, previous)
    monkeypatch.undo()
    assert seen and seen[0].startswith(".run.vprfuse-")
    assert _tree(out)["n.txt"] == "new" and "a.txt" not in _tree(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_atomic_file_keeps_the_name_and_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "m.npz"
    with atomic_file(target) as tmp:
        assert tmp.name == "m.npz" and tmp.parent.name.startswith(f".m.npz.vprfuse-{os.getpid()}-")
        tmp.write_text("x")
    assert target.read_text() == "x"
    with pytest.raises(RuntimeError), atomic_file(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError
    assert target.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]


def test_outputs_honour_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        out = _output(tmp_path / "run", {"a.txt": "1"})
        with atomic_file(tmp_path / "f.txt") as tmp:
            fd = os.open(tmp, os.O_CREAT | os.O_WRONLY, 0o600)  # as mkstemp-based writers do
            os.close(fd)
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o750
    assert stat.S_IMODE((tmp_path / "f.txt").stat().st_mode) == 0o640


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_sweep_removes_only_temporaries_of_dead_vprfuse_processes(tmp_path):
    dead = _dead_pid()
    host = fileio._HOST
    stale_dir = tmp_path / f".run.vprfuse-{dead}-{host}-abc123.tmp"
    stale_dir.mkdir()
    (stale_dir / "frames.csv").write_text("half")
    stale_file = tmp_path / f".x.npz.vprfuse-{dead}-{host}-zz9_.tmp"
    stale_file.write_text("half")
    keep = [
        tmp_path / f".run.vprfuse-{os.getpid()}-{host}-abc123.tmp",  # a live process (this one)
        tmp_path / f".run.vprfuse-{dead}-ffffff-abc123.tmp" if host != "ffffff" else tmp_path / "h",  # other host
        tmp_path / ".run.notes.tmp",  # a user's file with a similar name
        tmp_path / f"run.vprfuse-{dead}-{host}-abc123.tmp",  # not hidden: not ours
        tmp_path / "data.npz",
    ]
    for k in keep:
        k.write_text("keep")
    link = tmp_path / f".l.vprfuse-{dead}-{host}-abc123.tmp"
    link.symlink_to(tmp_path / "data.npz")
    removed = fileio.sweep_stale(tmp_path)
    assert sorted(removed) == sorted([stale_dir, stale_file])
    assert all(k.exists() for k in keep) and link.is_symlink()


def test_name_longer_than_the_file_system_allows_is_a_user_error(tmp_path):
    with pytest.raises(ConfigError, match="300 bytes"):
        fileio.check_writable(tmp_path / ("x" * 300))
    assert fileio.check_writable(tmp_path / "new" / "run") == tmp_path / "new" / "run"
    assert not (tmp_path / "new").exists() and list(tmp_path.iterdir()) == []


def test_a_folder_of_a_fixed_format_gets_no_marker_but_keeps_the_protections(tmp_path, monkeypatch):
    """E.g. a ROS 2 bag folder: exactly the files its writer made; replacing it still never hits the cwd."""
    bag = tmp_path / "bag"
    for text in ("first", "second"):
        with atomic_dir(bag, replace=True) as tmp:
            (tmp / "metadata.yaml").write_text(text)
    assert _tree(bag) == {"metadata.yaml": "second"}
    monkeypatch.chdir(bag)
    with pytest.raises(ConfigError, match="working directory"), atomic_dir(bag, replace=True):
        pass


def test_atomic_file_yields_an_empty_file_a_writer_may_recreate(tmp_path):
    with atomic_file(tmp_path / "a.bag") as tmp:
        assert tmp.is_file() and tmp.stat().st_size == 0
        tmp.unlink()  # writers such as rosbags' create the file themselves
        tmp.write_bytes(b"bag")
    assert (tmp_path / "a.bag").read_bytes() == b"bag"
