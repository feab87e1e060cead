"""The data-safety cases of docs/safety.md through the real command line: --force that cannot hurt, signals, no
litter, exact CSV, explained empties, one line (exit 2) for every user mistake before the work. Everything stays
under tmp_path."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vprfuse.app.cli import main
from vprfuse.app.outputs import vprfuse_file_format, write_csv
from vprfuse.datasets.bags import BagTopics, seconds_to_ns, write_bag
from vprfuse.datasets.synthetic import make_pair
from vprfuse.datasets.traverse import Traverse
from vprfuse.fileio import MARKER

TOPICS = BagTopics(image="/cam/image", odom="/wheel/odom", gt="/gt/odom")
WORK = "VPR matching"  # the progress line of the matching step: present only once the heavy work started


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    """A 25 m pair (SAD, ~420 query frames at 10 Hz, epoch stamps), a threshold monitor, a short and a
    'blinded' query, a query without ground truth and a small ROS1 bag."""
    root = tmp_path_factory.mktemp("safety")
    pair = make_pair("office", "normal", seed=4, length_m=25.0, descriptor="sad")
    ref, qry = pair.reference, pair.query
    images = qry.images
    for tr in (ref, qry):
        tr.images = None
        tr.metadata["tolerance_m"] = 0.5
    d = {"ref": ref.save(root / "ref.npz"), "qry": qry.save(root / "qry.npz")}
    d["short"] = qry.subset(np.flatnonzero(qry.odometer_m < 7.0)).save(root / "short.npz")
    blind = qry.subset(slice(None))
    blind.descriptors = blind.descriptors + np.float32(1000.0)  # every match far away: every fix rejected
    d["blind"] = blind.save(root / "blind.npz")
    nogt = qry.subset(slice(None))
    nogt.gt_xyyaw = None
    d["nogt"] = nogt.save(root / "nogt.npz")
    d["mon"] = root / "thr.npz"
    assert main(["train", "--pair", str(d["ref"]), str(d["qry"]), "--kind", "threshold", "--out", str(d["mon"])]) == 0
    small = qry.subset(slice(0, 40))
    small.images = images[:40]
    d["bag"] = write_bag(small, root / "small.bag", format="ros1", topics=TOPICS)
    return d


def _run_args(d, out, *extra, query="qry") -> list[str]:
    return ["smooth", "--reference", str(d["ref"]), "--query", str(d[query]), "--monitor", str(d["mon"]),
            "--out", str(out), *extra]  # fmt: skip


def _bag_flags() -> list[str]:
    return ["--image-topic", TOPICS.image, "--odom-topic", TOPICS.odom, "--descriptor", "sad"]


def _one_error(err: str, needle: str) -> str:
    assert "Traceback" not in err, err
    errors = [ln for ln in err.splitlines() if ln.startswith("vprfuse: error:")]
    assert len(errors) == 1 and needle in errors[0], err
    return errors[0]


def _tree(p: Path) -> dict[str, bytes]:
    return {str(f.relative_to(p)): f.read_bytes() for f in sorted(p.rglob("*")) if f.is_file()}


# ---------------------------------------------------------------------------------------------------------------
# data loss
def test_force_onto_the_working_directory_holding_the_inputs_is_refused(data, tmp_path, monkeypatch, capsys):
    """Issue: 'smooth ... --out . --force' run where the inputs live emptied the working directory."""
    for k in ("ref", "qry", "mon"):
        shutil.copy(data[k], tmp_path)
    (tmp_path / "notes.txt").write_text("my notes")
    before = _tree(tmp_path)
    monkeypatch.chdir(tmp_path)
    argv = ["smooth", "--reference", "ref.npz", "--query", "qry.npz", "--monitor", "thr.npz", "--out", ".", "--force"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    _one_error(err, "is the working directory")
    assert WORK not in err and _tree(tmp_path) == before


@pytest.mark.parametrize("target", ["parent", "home", "root"])
def test_force_onto_a_parent_of_the_working_directory_home_or_root_is_refused(
    data, tmp_path, monkeypatch, capsys, target
):
    work = tmp_path / "proj" / "work"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    home = tmp_path / "home"
    home.mkdir()
    (home / MARKER).write_text('{"tool": "vprfuse"}')  # refused even where it looks like a vprfuse output
    monkeypatch.setenv("HOME", str(home))
    out = {"parent": "..", "home": str(home), "root": "/"}[target]
    assert main(_run_args(data, out, "--force")) == 2
    _one_error(capsys.readouterr().err, {"parent": "working directory", "home": "home", "root": "root"}[target])
    assert work.is_dir() and (home / MARKER).is_file()


def test_force_onto_a_folder_holding_an_input_or_not_written_by_vprfuse_is_refused(data, tmp_path, capsys):
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    shutil.copy(data["qry"], inputs / "q.npz")
    (inputs / MARKER).write_text('{"tool": "vprfuse"}')  # even a vprfuse output, once it holds an input
    argv = _run_args(data, inputs, "--force")
    argv[argv.index("--query") + 1] = str(inputs / "q.npz")
    assert main(argv) == 2
    _one_error(capsys.readouterr().err, "holds an input of this run")
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter.tex").write_text("years of work")
    assert main(_run_args(data, foreign, "--force")) == 2
    _one_error(capsys.readouterr().err, f"no {MARKER}")
    assert (foreign / "chapter.tex").read_text() == "years of work" and (inputs / "q.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inputs", "thesis"]


def test_force_replaces_a_vprfuse_output_whole(data, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_run_args(data, out)) == 0
    (out / "notes.txt").write_text("the user's, added later")  # not vprfuse's: never deleted, the run refused
    assert main(_run_args(data, out, "--policy", "ungated", "--force")) == 2
    _one_error(capsys.readouterr().err, "holds 1 file(s) vprfuse did not write (notes.txt)")
    assert (out / "notes.txt").read_text() == "the user's, added later"
    (out / "notes.txt").unlink()
    (out / "frames.csv").write_text("stale")  # a file vprfuse wrote, changed since: replaced with the rest
    assert main(_run_args(data, out, "--policy", "ungated", "--force")) == 0
    assert (out / "frames.csv").read_text() != "stale"
    assert json.loads((out / "metrics.json").read_text())["policy"] == "ungated"
    assert json.loads((out / MARKER).read_text())["tool"] == "vprfuse"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_force_on_single_files_replaces_only_a_vprfuse_file_of_the_same_kind(data, tmp_path, capsys):
    """extract --out x.npz / train --out m.npz: never replace the user's own npz, nor a traverse by a monitor."""
    notes = tmp_path / "notes.npz"
    np.savez(notes, mine=np.arange(3))
    assert main(["extract", str(data["bag"]), *_bag_flags(), "--out", str(notes), "--force"]) == 2
    _one_error(capsys.readouterr().err, "is not a vprfuse traverse file")
    trav = tmp_path / "t.npz"
    shutil.copy(data["qry"], trav)
    train = ["train", "--pair", str(data["ref"]), str(data["qry"]), "--kind", "threshold", "--force", "--out"]
    assert main([*train, str(trav)]) == 2
    _one_error(capsys.readouterr().err, "(it is a traverse file)")
    assert main([*train, str(data["ref"])]) == 2  # an input of the run
    _one_error(capsys.readouterr().err, "is an input of this run")
    assert "mine" in np.load(notes).files and vprfuse_file_format(trav) == "traverse"
    assert main(["extract", str(data["bag"]), *_bag_flags(), "--out", str(trav), "--force"]) == 0
    assert len(Traverse.load(trav)) == 40
    mon = tmp_path / "m.npz"
    shutil.copy(data["mon"], mon)
    assert main([*train, str(mon)]) == 0 and vprfuse_file_format(mon) == "monitor"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz", "notes.npz", "t.npz"]


# ---------------------------------------------------------------------------------------------------------------
# signals and litter (subprocesses: a hook in the child pauses the real CLI mid-write until the signal comes)
def _child(hook: str, argv: list[str]) -> subprocess.Popen:
    prog = f"import sys, time\n{hook}\nfrom vprfuse.app.cli import main\nsys.exit(main({argv!r}))\n"
    return subprocess.Popen([sys.executable, "-c", prog], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _pause_after(module: str, name: str, once_when: str = "True") -> str:
    """Child hook: after ``module.name`` returns (first call where ``once_when`` holds), print PAUSE and sleep."""
    return (
        f"import {module} as _m\n_real = _m.{name}\n_done = []\n"
        "def _hook(*a, **k):\n"
        f"    if not _done and ({once_when}):\n"
        "        _done.append(1)\n"
        "        r = _real(*a, **k)\n"
        "        print('PAUSE', flush=True)\n"
        "        time.sleep(60)\n"
        "        return r\n"
        "    return _real(*a, **k)\n"
        f"_m.{name} = _hook\n"
    )


def _signal_child(ch: subprocess.Popen, sig: int) -> tuple[int, str]:
    line = ch.stdout.readline()
    assert "PAUSE" in line, ch.stderr.read()
    ch.send_signal(sig)
    _, err = ch.communicate(timeout=60)
    return ch.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_mid_write_clean_up_and_exit_128_plus_n(data, tmp_path, sig):
    out = tmp_path / "run"
    ch = _child(_pause_after("vprfuse.app.outputs", "write_tum"), _run_args(data, out))
    rc, err = _signal_child(ch, sig)
    assert rc == 128 + sig, err
    lines = [ln for ln in err.splitlines() if ln.startswith("vprfuse:")]
    assert lines == [f"vprfuse: interrupted by {signal.Signals(sig).name}; {out} was not written; temporary files "
                     "removed"], err  # fmt: skip
    assert "Traceback" not in err and list(tmp_path.iterdir()) == []


def test_an_interrupt_between_the_folder_and_the_bag_says_which_was_written(data, tmp_path):
    out, bag = tmp_path / "run", tmp_path / "run.mcap"
    ch = _child(_pause_after("vprfuse.app.outputs", "write_smooth"), _run_args(data, out, "--out-bag", str(bag)))
    rc, err = _signal_child(ch, signal.SIGINT)
    assert rc == 130 and f"{out} holds the complete new output; {bag} was not written" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_extract_interrupted_leaves_no_temporary(data, tmp_path):
    out = tmp_path / "x.npz"
    argv = ["extract", str(data["bag"]), *_bag_flags(), "--out", str(out)]
    ch = _child(_pause_after("numpy", "savez_compressed"), argv)
    rc, err = _signal_child(ch, signal.SIGTERM)
    assert rc == 143 and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("when", ["before_swap", "after_swap"])
def test_force_interrupted_says_truthfully_what_is_on_disk(data, tmp_path, when):
    """Issue: an interrupt while --force removed the old output left it half-deleted, and the message said
    'no output was written'. Now the path holds the whole old or the whole new output, and the message says which."""
    out = tmp_path / "run"
    assert main(_run_args(data, out, "--policy", "ungated")) == 0
    old = _tree(out)
    if when == "before_swap":
        hook = _pause_after("vprfuse.app.outputs", "write_tum")
    else:  # pause inside the removal of the old output, after half of it is gone
        hook = (
            "import shutil, os\n_real = shutil.rmtree\n_done = []\n"
            "def _slow(path, *a, **k):\n"
            "    names = sorted(os.listdir(path)) if os.path.isdir(path) else []\n"
            "    if not _done and 'trajectory.tum' in names:\n"
            "        _done.append(1)\n"
            "        for n in names[: len(names) // 2]:\n"
            "            p = os.path.join(path, n)\n"
            "            _real(p) if os.path.isdir(p) else os.unlink(p)\n"
            "        print('PAUSE', flush=True)\n"
            "        time.sleep(60)\n"
            "    return _real(path, *a, **k)\n"
            "shutil.rmtree = _slow\n"
        )
    ch = _child(hook, _run_args(data, out, "--policy", "gated", "--force"))
    rc, err = _signal_child(ch, signal.SIGINT)
    assert rc == 130, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    policy = json.loads((out / "metrics.json").read_text())["policy"]
    if when == "before_swap":
        assert f"{out} was left as it was" in err and _tree(out) == old
    else:
        assert f"{out} holds the complete new output" in err and policy == "gated"
        assert {"trajectory.tum", "frames.csv", "metrics.json", MARKER} <= set(_tree(out))


def test_leftovers_of_a_killed_run_are_swept_by_the_next_run(data, tmp_path):
    out = tmp_path / "run"
    ch = _child(_pause_after("vprfuse.app.outputs", "write_tum"), _run_args(data, out))
    assert "PAUSE" in ch.stdout.readline()
    ch.kill()
    ch.communicate(timeout=60)
    (left,) = tmp_path.iterdir()
    assert left.name.startswith(f".run.vprfuse-{ch.pid}-") and left.name.endswith(".tmp")
    (tmp_path / ".run.mine.tmp").write_text("a user's file that only looks similar")
    assert main(_run_args(data, tmp_path / "run2")) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.mine.tmp", "run2"]


def test_outputs_honour_the_umask(data, tmp_path):
    old = os.umask(0o022)
    try:
        assert main(_run_args(data, tmp_path / "run")) == 0
        train = ["train", "--pair", str(data["ref"]), str(data["qry"]), "--kind", "threshold"]
        assert main([*train, "--out", str(tmp_path / "m.npz")]) == 0
    finally:
        os.umask(old)

    def mode(p):
        return stat.S_IMODE((tmp_path / p).stat().st_mode)

    assert (mode("run"), mode("run/frames.csv"), mode("run/figures"), mode("m.npz")) == (0o755, 0o644, 0o755, 0o644)


# ---------------------------------------------------------------------------------------------------------------
# precision
def test_frames_csv_keeps_nanosecond_stamps_and_every_float_bitwise(data, tmp_path):
    """Issue: 400 frames at 10 Hz got 5 distinct time_s values (9 significant digits of an epoch stamp)."""
    out = tmp_path / "run"
    assert main(_run_args(data, out)) == 0
    q = Traverse.load(data["qry"])
    with open(out / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(q) >= 400 and q.times_s[0] > 1e9
    t = np.array([float(r["time_s"]) for r in rows])
    assert np.array_equal(t.view(np.int64), q.times_s.view(np.int64))
    assert len(set(r["time_s"] for r in rows)) == len(rows)
    assert [int(r["stamp_ns"]) for r in rows] == seconds_to_ns(q.times_s).tolist()
    for name in ("match_distance", "probability", "est_x_m", "est_yaw_rad", "gt_y_m", "along_track_error_m"):
        col = np.array([float(r[name]) if r[name] else np.nan for r in rows])
        assert np.isfinite(col).any() and len({r[name] for r in rows}) > len(rows) // 2, name


def test_every_float_round_trips_bitwise(tmp_path):
    cols = {
        "a": np.array([0.1 + 0.2, 1e-300, -0.0, 5e-324, 1.7e9 + 1e-7, np.pi, np.nan, np.inf, -np.inf]),
        "f32": np.array([0.1, 3.3, -2.5e-8, 7.0, 1e30, 0, 1, np.nan, 3], dtype=np.float32),
    }
    with open(write_csv(tmp_path / "f.csv", cols), newline="") as fh:
        back = list(csv.DictReader(fh))
    for name, col in cols.items():
        want = col.astype(np.float64)
        read = np.array([float(r[name]) if r[name] else np.nan for r in back])
        nan = np.isnan(want)
        assert np.array_equal(np.isnan(read), nan), name
        assert np.array_equal(read[~nan].view(np.int64), want[~nan].view(np.int64)), name


# ---------------------------------------------------------------------------------------------------------------
# explained empties
def test_query_shorter_than_the_evaluation_start_is_refused_before_the_work(data, tmp_path, capsys):
    """Issue: a query under ~10 m gave all-NaN metrics, exit 0, no explanation."""
    out = tmp_path / "run"
    assert main(_run_args(data, out, query="short")) == 2
    err = capsys.readouterr().err
    _one_error(err, "m long (wheel odometry) and scoring starts after 10 m")
    assert WORK not in err and not out.exists()
    assert main(_run_args(data, out, "--allow-unscored", query="short")) == 0
    err = capsys.readouterr().err
    assert "vprfuse: warning: gated: not scored: the query is" in err
    assert "scoring starts after 10 m" in json.loads((out / "metrics.json").read_text())["not_scored"]


def test_query_without_ground_truth_needs_allow_unscored(data, tmp_path, capsys):
    assert main(_run_args(data, tmp_path / "a", query="nogt")) == 2
    _one_error(capsys.readouterr().err, "no ground truth")
    assert main(_run_args(data, tmp_path / "b", "--allow-unscored", query="nogt")) == 0
    assert "no ground truth" in json.loads((tmp_path / "b" / "metrics.json").read_text())["not_scored"]


def test_never_localized_query_is_explained_and_exits_3_unless_allowed(data, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_run_args(data, out, query="blind")) == 3
    err = capsys.readouterr().err
    assert "vprfuse: warning: gated: not scored: policy 'gated' localized none of the" in err
    assert "--allow-unscored" in err
    m = json.loads((out / "metrics.json").read_text())
    assert "localized none" in m["not_scored"] and m["metrics"]["n_localized"] == 0
    assert m["metrics"]["along_track_mean_m"] is None  # NaN in JSON, now with its reason beside it
    assert main(_run_args(data, tmp_path / "ok", "--allow-unscored", query="blind")) == 0
    cmp = tmp_path / "cmp"
    argv = _run_args(data, cmp, "--policies", "ungated,gated", query="blind")
    argv[0] = "compare"
    assert main(argv) == 0  # one policy scored: the comparison says which one was not, and why
    rows = json.loads((cmp / "metrics.json").read_text())
    assert rows["ungated"]["not_scored"] is None and "localized none" in rows["gated"]["not_scored"]
    argv = _run_args(data, tmp_path / "cmp2", "--policies", "gated", query="blind")
    argv[0] = "compare"
    assert main(argv) == 3


# ---------------------------------------------------------------------------------------------------------------
# one line, exit 2, before the work
def _as_unprivileged(cmd: list[str]) -> list[str]:
    """Root ignores folder permissions: run the command without the capabilities that let it (util-linux setpriv)."""
    if os.geteuid() != 0:
        return cmd
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: a read-only folder cannot be made")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search", "--", *cmd]


def test_read_only_output_folder_is_refused_before_the_work(data, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        cmd = _as_unprivileged([sys.executable, "-m", "vprfuse", *_run_args(data, ro / "run")])
        p = subprocess.run(cmd, capture_output=True, text=True)
    finally:
        ro.chmod(0o755)
    assert p.returncode == 2, p.stderr
    _one_error(p.stderr, "cannot write in")
    assert WORK not in p.stderr and list(ro.iterdir()) == []


@pytest.mark.parametrize("value", ["1e4", "nan", "inf", "0", "-1", "0.001", "abc"])
def test_tolerance_out_of_range_is_an_argument_error(data, tmp_path, capsys, value):
    """Issue: --tolerance 1e4 ended in a GTSAM IndeterminateSystem traceback."""
    assert main(_run_args(data, tmp_path / "run", "--tolerance", value)) == 2
    err = capsys.readouterr().err
    _one_error(err, "argument --tolerance")
    assert err.endswith("; see 'vprfuse smooth --help'\n") and not (tmp_path / "run").exists()


def test_tolerance_recorded_in_a_traverse_is_bounded_too(data, tmp_path, capsys):
    q = Traverse.load(data["qry"])
    q.metadata["tolerance_m"] = 1e4
    path = q.save(tmp_path / "q.npz")
    argv = _run_args(data, tmp_path / "run")
    argv[argv.index("--query") + 1] = str(path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    _one_error(err, "tolerance 10000.0 m is outside 0.01..100 m")
    assert WORK not in err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["train", "--pair", "a", "b", "--epochs", "0", "--out", "m.npz"], "argument --epochs"),
        (["train", "--pair", "a", "b", "--alpha", "nan", "--out", "m.npz"], "argument --alpha"),
        (["train", "--pair", "a", "b", "--seed", "-1", "--out", "m.npz"], "argument --seed"),
        (["extract", "x.bag", "--rate", "0", "--out", "x.npz"], "argument --rate"),
        (["experiment", "1", "--set", "a", "b", "1", "--monitor", "m", "--iterations", "0"], "argument --iterations"),
        (["smooth", "--reference", "r.npz"], "the following arguments are required"),
        (["smooth", "--mode", "fast"], "argument --mode: invalid choice"),
        (["bogus"], "invalid choice"),
    ],
)
def test_argument_errors_are_one_line_with_a_hint(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("vprfuse: error: ") and needle in err[0], err
    cmd = argv[0] if argv[0] != "bogus" else None
    assert err[0].endswith(f"; see 'vprfuse {cmd} --help'" if cmd else "; see 'vprfuse --help'")


@pytest.mark.parametrize(
    "toml, needle",
    [
        ('topics = "/cam/image"\n', "key 'topics' is a string; expected a table [topics]"),
        ("[topic]\nimage = 'x'\n", "unknown table or key 'topic'"),
        ("[topics]\nimg = 'x'\n", "unknown key 'img' in [topics]"),
        ("[extract]\nrate_hz = 'fast'\n", "[extract] rate_hz is 'fast'"),
        ("[extract]\nrate_hz = 0\n", "[extract] rate_hz is 0"),
    ],
)
def test_config_is_checked_against_its_schema(data, tmp_path, capsys, toml, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(toml)
    out = tmp_path / "x.npz"
    assert main(["extract", str(data["bag"]), "--config", str(cfg), "--out", str(out)]) == 2
    _one_error(capsys.readouterr().err, needle)
    assert not out.exists()


def test_output_name_longer_than_255_bytes_is_refused_before_the_work(data, tmp_path, capsys):
    assert main(_run_args(data, tmp_path / ("x" * 300))) == 2
    err = capsys.readouterr().err
    _one_error(err, "output name is 300 bytes long")
    assert WORK not in err and list(tmp_path.iterdir()) == []


def test_closed_stdout_is_a_normal_end(data):
    """Issue: 'vprfuse inspect BAG | head -3' ended in a BrokenPipeError traceback."""
    p = subprocess.Popen(
        [sys.executable, "-m", "vprfuse", "inspect", str(data["bag"])],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    p.stdout.close()  # the reader is gone before anything is written
    err = p.stderr.read()
    assert p.wait(timeout=120) == 0 and "Traceback" not in err and "BrokenPipe" not in err, err
