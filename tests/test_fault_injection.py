"""Fault injection: small bags of each storage kind, damaged at any byte, through the real command line.

Each damaged bag is truncated at a byte, overwritten with random bytes at an offset, or has a block zeroed, then
extracted with ``vprfuse extract``. The property: exit 0 with every frame, or exit 2 with exactly one
``vprfuse: error:`` line and no output file; never a traceback, never fewer frames without a word. Hypothesis is
derandomized, so CI runs the same damaged bags every time. Set ``VPRFUSE_FAULT_COUNTS`` to a file name to get the
counts per kind (tried, read whole, refused, silent losses, tracebacks) as JSON.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vprfuse.app.cli import main
from vprfuse.datasets import bags
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import BagError

N_FRAMES = 30
T0_NS = 1_700_000_000 * 10**9
TOPICS = ["--image-topic", "/cam", "--odom-topic", "/odom", "--gt-topic", "/gt"]
# every image becomes a frame (a 1 kHz sampling rate keeps a 10 Hz camera whole), SAD descriptors are cheap
EXTRACT = ["--descriptor", "sad", "--rate", "1000"]
EXAMPLES = 40  # per kind
COUNTS: dict[str, Counter] = {}

# damage: (kind, offset or cut, payload); offsets are taken modulo the file size
DAMAGE = st.one_of(
    st.tuples(st.just("truncate"), st.integers(0, 2**31), st.just(b"")),
    st.tuples(st.just("random"), st.integers(0, 2**31), st.binary(min_size=1, max_size=512)),
    st.tuples(st.just("zeros"), st.integers(0, 2**31), st.integers(1, 4096).map(bytes)),
)


def _small_log(path: Path, fmt: str) -> Path:
    """30 frames at 10 Hz: 12x16 images (PNG-compressed in the mcap), odometry and ground truth 20 ms earlier."""
    rng = np.random.default_rng(7)
    images = rng.integers(0, 256, (N_FRAMES, 12, 16), dtype=np.uint8)
    with bags.open_writer(path, fmt) as w:
        cam = w.add_topic("/cam", bags.COMPRESSED_IMAGE if fmt == "ros2-mcap" else bags.IMAGE)
        odom, gt = w.add_topic("/odom", bags.ODOMETRY), w.add_topic("/gt", bags.ODOMETRY)
        for i in range(N_FRAMES):
            ns = T0_NS + i * 100_000_000
            pose = (0.05 * i, 0.01 * i, 0.02 * i)  # 0.5 m/s, turning slowly
            w.write(odom, ns - 20_000_000, w.build.odometry(i, ns - 20_000_000, "odom", pose))
            w.write(gt, ns - 20_000_000, w.build.odometry(i, ns - 20_000_000, "map", (1 + pose[0], pose[1], pose[2])))
            img = images[i]
            w.write(cam, ns, w.build.compressed_image(i, ns, img) if fmt == "ros2-mcap" else w.build.image(i, ns, img))
    return path


def _storage_file(bag: Path) -> Path:
    return bag if bag.is_file() else next(f for f in bag.iterdir() if f.suffix in (".db3", ".mcap"))


def _damage(bag: Path, damage: tuple[str, int, bytes]) -> None:
    f = _storage_file(bag)
    data = bytearray(f.read_bytes())
    how, at, payload = damage
    at %= len(data)
    if how == "truncate":
        del data[at:]
    else:
        data[at : at + len(payload)] = payload[: len(data) - at]
    f.write_bytes(bytes(data))


def _extract(bag: Path, out: Path, *extra: str) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["extract", str(bag), *TOPICS, *EXTRACT, *extra, "--out", str(out)])
    return rc, err.getvalue()


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("intact")
    logs = {fmt: _small_log(root / ("log.bag" if fmt == "ros1" else f"log_{fmt}"), fmt) for fmt in bags.FORMATS}
    for fmt, bag in logs.items():  # the undamaged bags read whole
        rc, err = _extract(bag, root / f"{fmt}.npz")
        assert rc == 0, err
        assert len(Traverse.load(root / f"{fmt}.npz")) == N_FRAMES
    yield logs
    if os.environ.get("VPRFUSE_FAULT_COUNTS"):
        Path(os.environ["VPRFUSE_FAULT_COUNTS"]).write_text(json.dumps({k: dict(v) for k, v in COUNTS.items()}))


def _check(kind: str, rc: int, err: str, out: Path, allow_partial: bool = False) -> None:
    """The property, with the outcome counted."""
    counts = COUNTS.setdefault(kind, Counter())
    counts["tried"] += 1
    errors = [line for line in err.splitlines() if line.startswith("vprfuse: error:")]
    if "Traceback" in err or rc not in (0, 2):
        counts["tracebacks"] += 1
        pytest.fail(f"{kind}: exit {rc} with a traceback:\n{err}")
    if rc == 2:
        counts["refused"] += 1
        assert len(errors) == 1, err
        assert list(out.parent.iterdir()) == [], "an output or a temporary file was left behind"
        return
    tr = Traverse.load(out)
    if len(tr) == N_FRAMES and tr.metadata["partial_read"] is None:
        counts["whole"] += 1
        assert not errors
        return
    if allow_partial and tr.metadata["partial_read"] is not None and "vprfuse: warning: partial read" in err:
        counts["partial, said so"] += 1
        return
    counts["silent losses"] += 1
    pytest.fail(f"{kind}: exit 0 with {len(tr)} of {N_FRAMES} frames and no word of it:\n{err}")


def _bag_name(kind: str) -> str:
    return "log.bag" if kind == "ros1" else f"log_{kind}"


@contextlib.contextmanager
def _damaged_copy(intact: dict[str, Path], kind: str, damage: tuple[str, int, bytes]):
    """A damaged copy of the kind's bag and an empty output folder: (bag, out file)."""
    with tempfile.TemporaryDirectory() as tmp:
        bag, out = Path(tmp) / "in" / _bag_name(kind), Path(tmp) / "out" / "out.npz"
        bag.parent.mkdir()
        out.parent.mkdir()
        (shutil.copy2 if intact[kind].is_file() else shutil.copytree)(intact[kind], bag)
        _damage(bag, damage)
        yield bag, out


_SETTINGS = {
    "derandomize": True,
    "deadline": None,
    "database": None,
    "suppress_health_check": [HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
}


@pytest.mark.parametrize("kind", bags.FORMATS)
@settings(max_examples=EXAMPLES, **_SETTINGS)
@given(damage=DAMAGE)
def test_a_damaged_bag_is_read_whole_or_refused_in_one_line(intact, kind, damage):
    with _damaged_copy(intact, kind, damage) as (bag, out):
        rc, err = _extract(bag, out)
        _check(kind, rc, err, out)


@pytest.mark.parametrize("kind", bags.FORMATS)
@settings(max_examples=EXAMPLES // 4, **_SETTINGS)
@given(damage=DAMAGE)
def test_allow_partial_keeps_what_it_can_and_says_so(intact, kind, damage):
    with _damaged_copy(intact, kind, damage) as (bag, out):
        rc, err = _extract(bag, out, "--allow-partial")
        _check(f"{kind} --allow-partial", rc, err, out, allow_partial=True)


@pytest.mark.parametrize("kind", bags.FORMATS)
def test_the_real_entry_point_refuses_a_truncated_bag_in_one_line(intact, kind, tmp_path):
    bag = tmp_path / _bag_name(kind)
    (shutil.copy2 if intact[kind].is_file() else shutil.copytree)(intact[kind], bag)
    _damage(bag, ("truncate", len(_storage_file(bag).read_bytes()) * 2 // 3, b""))
    out = tmp_path / "out.npz"
    cmd = [sys.executable, "-m", "vprfuse", "extract", str(bag), *TOPICS, *EXTRACT, "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.startswith("vprfuse: error:")]
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "truncated or corrupt" in lines[0] and not out.exists()


# ---- damaged logs and odometry jumps that once went through silently, as regression tests ------------------------

N_BIG = 142
BIG_FLAGS = ["--image-topic", "/cam", "--odom-topic", "/odom", "--gt-topic", "/gt", "--descriptor", "sad"]


def _big_log(path: Path, fmt: str, image_format: str, colour: bool = False) -> Path:
    """142 synthetic frames (the size of the reported log); ``colour`` swaps in 96x128 BGR noise (5 MiB of chunks)."""
    from vprfuse.datasets.synthetic import make_pair

    q = make_pair("office", "normal", seed=5, length_m=20.0).query.subset(slice(0, N_BIG))
    if colour:
        q.images = np.random.default_rng(9).integers(0, 256, (N_BIG, 96, 128, 3), dtype=np.uint8)
    topics = bags.BagTopics(image="/cam", odom="/odom", gt="/gt")
    return bags.write_bag(q, path, format=fmt, topics=topics, image_format=image_format)


def _cli(*argv: str) -> tuple[int, str, str]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


def _lines(text: str, prefix: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(prefix)]


def test_the_reported_mcap_with_4_kib_of_random_bytes_in_the_middle(tmp_path):
    """Reported: a ROS2 mcap with 4 KiB of random bytes in the middle gave 21 of 142 frames with exit 0."""
    bag = _big_log(tmp_path / "q", "ros2-mcap", "compressed")
    f = _storage_file(bag)
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 4096] = np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    f.write_bytes(bytes(data))
    out = tmp_path / "q.npz"

    rc, _, err = _cli("extract", str(bag), *BIG_FLAGS, "--out", str(out))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "Traceback" not in err and not out.exists()
    read = int(line.split(" could be read")[0].split()[-1])
    assert 0 < read < N_BIG
    assert f"has {N_BIG} messages by the bag's metadata.yaml but {read} could be read" in line
    assert "the loss starts in the chunk at byte" in line and f.name in line
    rc, _, err = _cli("inspect", str(bag))
    assert rc == 2 and len(_lines(err, "vprfuse: error:")) == 1

    rc, _, err = _cli("extract", str(bag), *BIG_FLAGS, "--allow-partial", "--out", str(out))
    (warning,) = _lines(err, "vprfuse: warning:")
    assert rc == 0 and "partial read allowed" in warning and not _lines(err, "vprfuse: error:")
    tr = Traverse.load(out)
    rec = tr.metadata["partial_read"]
    assert len(tr) == read and rec["message"] in warning
    assert rec["topics"]["/cam"] == {"expected": N_BIG, "read": read}
    rc, stdout, err = _cli("inspect", str(bag), "--allow-partial")
    assert rc == 0 and f"{read} of {N_BIG}" in stdout and "DAMAGED" in stdout
    assert len(_lines(err, "vprfuse: warning:")) == 1
    # the library readers alike
    with pytest.raises(BagError, match=f"{N_BIG} messages"):
        list(bags.iter_messages(bag, ["/odom"]))
    with pytest.warns(bags.PartialReadWarning, match="partial read allowed"):
        assert len(bags.read_poses(bag, "/odom", allow_partial=True)) == read


def test_allow_partial_reads_on_after_an_unreadable_chunk(tmp_path):
    """A ROS1 bag with 64 KiB zeroed in its third chunk: refused; with --allow-partial the chunks after it are kept."""
    from vprfuse.datasets.bags.damage import index_blocks
    from vprfuse.datasets.bags.reader import open_bag

    bag = _big_log(tmp_path / "q.bag", "ros1", "raw", colour=True)
    with open_bag(bag) as b:
        blocks = index_blocks(b)
    assert len(blocks) >= 4
    data = bytearray(bag.read_bytes())
    start = blocks[2].offset + 512  # past the chunk's header (read on opening), over at least one record header
    data[start : start + 65536] = bytes(65536)
    bag.write_bytes(bytes(data))
    out = tmp_path / "q.npz"

    rc, _, err = _cli("extract", str(bag), *BIG_FLAGS, "--out", str(out))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "truncated or corrupt; cannot read messages after receive time" in line and not out.exists()

    rc, _, err = _cli("extract", str(bag), *BIG_FLAGS, "--allow-partial", "--out", str(out))
    assert rc == 0 and len(_lines(err, "vprfuse: warning:")) == 1
    tr = Traverse.load(out)
    assert N_BIG - blocks[2].counts["/cam"] <= len(tr) < N_BIG  # at most the damaged chunk is lost
    t = bags.seconds_to_ns(tr.times_s)
    assert t[-1] >= blocks[-1].start_ns  # read on to the last chunk
    assert (np.diff(t) > 10**9).any()  # with the damaged chunk's span missing
    assert tr.metadata["partial_read"]["topics"]["/cam"] == {"expected": N_BIG, "read": len(tr)}


def test_a_1_km_odometry_jump_is_refused_unless_the_limit_is_raised(tmp_path):
    """Reported: a 1 km jump in one odometry message went through without a word."""
    from vprfuse.datasets.synthetic import make_pair

    q = make_pair("office", "normal", seed=6, length_m=15.0).query
    odom = q.odom_xyyaw.copy()
    odom[60:, 0] += 1000.0
    jump = bags.write_bag(Traverse(q.times_s, odom, q.gt_xyyaw, images=q.images), tmp_path / "jump.bag")
    stamp = bags.seconds_to_ns(q.times_s[60:61])[0] / 1e9
    out = tmp_path / "j.npz"
    flags = ["--image-topic", "/camera/image_raw", "--odom-topic", "/odom", "--descriptor", "sad"]
    rc, _, err = _cli("extract", str(jump), *flags, "--out", str(out))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and not out.exists()
    assert "topic '/odom' message 60" in line and f"stamp {stamp:.9f} s" in line and "max_speed = 5" in line
    assert _cli("extract", str(jump), *flags, "--max-speed", "2e4", "--out", str(out))[0] == 0
    cfg = tmp_path / "c.toml"
    cfg.write_text("[extract]\nmax_speed = 2e4\n")
    assert _cli("extract", str(jump), *flags, "--config", str(cfg), "--force", "--out", str(out))[0] == 0
    assert _cli("extract", str(jump), *flags, "--max-speed", "0", "--force", "--out", str(out))[0] == 2

    turn = q.odom_xyyaw.copy()
    turn[40:, 2] = np.angle(np.exp(1j * (turn[40:, 2] + 2.0)))  # a heading reset of 2 rad
    reset = bags.write_bag(Traverse(q.times_s, turn, images=q.images), tmp_path / "reset.bag")
    rc, _, err = _cli("extract", str(reset), *flags, "--out", str(tmp_path / "r.npz"))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "message 40" in line and "max_yaw_rate" in line
    assert _cli("extract", str(reset), *flags, "--max-yaw-rate", "inf", "--out", str(tmp_path / "r.npz"))[0] == 0


def _sqlite_without(intact, folder: Path, lost: slice) -> Path:
    """A copy of the ROS2 sqlite3 bag whose database lost the '/cam' messages ``lost`` (in time order)."""
    import sqlite3

    shutil.copytree(intact["ros2-sqlite"], folder)
    with contextlib.closing(sqlite3.connect(_storage_file(folder))) as db, db:
        topic_id = db.execute("SELECT id FROM topics WHERE name = '/cam'").fetchone()[0]
        ids = [r[0] for r in db.execute("SELECT id FROM messages WHERE topic_id = ? ORDER BY timestamp", (topic_id,))]
        db.executemany("DELETE FROM messages WHERE id = ?", [(i,) for i in ids[lost]])
    return folder


def test_sqlite_rows_missing_against_metadata_yaml(intact, tmp_path):
    """A ROS2 sqlite3 bag whose database lost rows its metadata.yaml counts: refused, naming where."""
    bag = _sqlite_without(intact, tmp_path / "lost", slice(10, 15))
    link = tmp_path / "link.db3"
    link.symlink_to(_storage_file(bag))
    for path in (bag, _storage_file(bag), link):  # the folder, its .db3 file on its own, a link to that file
        rc, _, err = _cli("extract", str(path), *TOPICS, *EXTRACT, "--out", str(tmp_path / "o.npz"))
        (line,) = _lines(err, "vprfuse: error:")
        assert rc == 2 and f"topic '/cam' has {N_FRAMES} messages by the bag's metadata.yaml but {N_FRAMES - 5}" in line
        assert "messages are missing after message 9" in line and not (tmp_path / "o.npz").exists()
    # the .db3 without its folder: nothing to count against, and the user is told so
    alone = tmp_path / "alone.db3"
    shutil.copy(_storage_file(bag), alone)
    rc, _, err = _cli("extract", str(alone), *TOPICS, *EXTRACT, "--out", str(tmp_path / "o.npz"))
    (line,) = _lines(err, "vprfuse: warning:")
    assert rc == 0 and "without its folder's metadata.yaml" in line


def test_sqlite_rows_missing_here_and_there_are_not_placed_at_the_end(intact, tmp_path):
    bag = _sqlite_without(intact, tmp_path / "spread", slice(5, -5, 10))  # single messages, spread out
    rc, _, err = _cli("extract", str(bag), *TOPICS, *EXTRACT, "--out", str(tmp_path / "o.npz"))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "missing here and there" in line, line


# ---- time: a frame's odometry and ground truth come from messages near its stamp ---------------------------------

N_TIMED = 150


def _timed_log(path: Path, odom_missing: range = range(0), gt_until: int = N_TIMED) -> Path:
    """150 frames at 10 Hz, robot at 0.5 m/s; odometry and ground truth 20 ms before each image.

    ``odom_missing``: frames whose odometry message is not written (a stall of the topic); ``gt_until``: the ground
    truth stops after this many frames.
    """
    rng = np.random.default_rng(3)
    images = rng.integers(0, 256, (N_TIMED, 12, 16), dtype=np.uint8)
    with bags.open_writer(path, "ros1") as w:
        cam = w.add_topic("/cam", bags.IMAGE)
        odom, gt = w.add_topic("/odom", bags.ODOMETRY), w.add_topic("/gt", bags.ODOMETRY)
        for i in range(N_TIMED):
            ns = T0_NS + i * 100_000_000
            pose = (0.05 * i, 0.0, 0.0)
            if i not in odom_missing:
                w.write(odom, ns - 20_000_000, w.build.odometry(i, ns - 20_000_000, "odom", pose))
            if i < gt_until:
                w.write(gt, ns - 20_000_000, w.build.odometry(i, ns - 20_000_000, "map", (pose[0], 1.0, 0.0)))
            w.write(cam, ns, w.build.image(i, ns, images[i]))
    return path


def _frames_without_message(present: list[int], max_age_s: float = 0.5) -> int:
    """Frames with no message of a topic (stamped 20 ms before the frames ``present``) within ``max_age_s``."""
    msg = np.array(present) * 0.1 - 0.02
    frames = np.arange(N_TIMED) * 0.1
    return int((np.abs(frames[:, None] - msg[None, :]).min(axis=1) > max_age_s + 1e-9).sum())


def test_an_odometry_stall_is_refused_or_its_frames_left_out_and_counted(tmp_path):
    """Reported: /odom silent for 10 s gave 100 frames one stale pose, then one 3.2 m step, exit 0."""
    missing = range(30, 130)
    bag = _timed_log(tmp_path / "stall.bag", odom_missing=missing)
    out = tmp_path / "s.npz"
    rc, _, err = _cli("extract", str(bag), *TOPICS, *EXTRACT, "--out", str(out))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and not out.exists() and "Traceback" not in err
    first_gap = T0_NS / 1e9 + 3.4  # frame 34 is the first more than 0.5 s from message 29
    assert "topic '/odom' has no message within 0.5 s" in line and f"stamp {first_gap:.9f} s" in line
    assert "a gap of 10.100 s" in line and "--allow-gaps" in line

    rc, _, err = _cli("extract", str(bag), *TOPICS, *EXTRACT, "--allow-gaps", "--out", str(out))
    assert rc == 0, err
    tr = Traverse.load(out)
    n_gap = _frames_without_message([i for i in range(N_TIMED) if i not in missing])
    assert n_gap == 91 and len(tr) == N_TIMED - n_gap
    assert tr.metadata["gaps"] == {"odom": {"topic": "/odom", "frames": n_gap, "first_stamp_s": first_gap}}
    assert tr.metadata["n_gap_frames"] == n_gap
    # no stale pose: every kept frame's odometry is within 0.5 s of travel (0.25 m) of where the robot was
    truth = 0.5 * (tr.times_s - T0_NS / 1e9 + 0.02)  # the poses written are those of the message stamps
    assert np.abs(tr.odom_xyyaw[:, 0] - truth).max() <= 0.25 + 1e-9
    # frames between two close messages get the pose interpolated to their stamp, on the line here; the 11 with
    # one close message (29-33 and 125-129 at the stall's ends, 149 after the last message) hold that message's
    on_line = np.abs(tr.odom_xyyaw[:, 0] - truth) < 1e-6  # float64 seconds at epoch scale: 0.24 us steps
    assert on_line.sum() == len(tr) - 11


def test_ground_truth_that_ends_early_is_refused_or_the_rest_left_unscored(tmp_path):
    """Reported: the frames after the ground truth ended were scored against its last pose (4.7 m, precision 0)."""
    bag = _timed_log(tmp_path / "gt.bag", gt_until=75)
    out = tmp_path / "g.npz"
    rc, _, err = _cli("extract", str(bag), *TOPICS, *EXTRACT, "--out", str(out))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and not out.exists()
    assert "topic '/gt' has no message within 0.5 s" in line and "its last message is at" in line

    rc, _, err = _cli("extract", str(bag), *TOPICS, *EXTRACT, "--allow-gaps", "--out", str(out))
    assert rc == 0, err
    tr = Traverse.load(out)
    n_gap = _frames_without_message(list(range(75)))
    # frames 74-78 lie within 0.5 s of the last message and hold it; the 71 after them are left out and counted
    assert tr.metadata["gaps"]["gt"]["frames"] == n_gap == N_TIMED - 79 and len(tr) == 79
    # every frame left is scored against a ground truth of its own time, never the last pose held on
    np.testing.assert_allclose(tr.gt_xyyaw[:74, 0], 0.5 * (tr.times_s[:74] - T0_NS / 1e9 + 0.02), atol=1e-6)
    np.testing.assert_array_equal(tr.gt_xyyaw[74:, 0], 0.05 * 74)
    # and what was left out stays on record in what is computed from it
    args = ["smooth", "--policy", "robust:cauchy", "--reference", str(out), "--query", str(out), "--tolerance", "3"]
    rc, _, err = _cli(*args, "--allow-unscored", "--out", str(tmp_path / "s"))  # 3.9 m: shorter than the warm-up
    assert rc == 0, err
    record = json.loads((tmp_path / "s" / "metrics.json").read_text())["metadata"]["inputs"]
    assert record["query"]["gaps"]["gt"]["frames"] == n_gap and record["query"]["partial_read"] is None


def test_the_same_topic_for_odometry_and_ground_truth_is_refused(tmp_path):
    bag = _timed_log(tmp_path / "same.bag")
    flags = ["--image-topic", "/cam", "--odom-topic", "/odom", "--gt-topic", "/odom", *EXTRACT]
    rc, _, err = _cli("extract", str(bag), *flags, "--out", str(tmp_path / "o.npz"))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "'odom_topic' and 'gt_topic' are both '/odom'" in line and "Traceback" not in err
    assert not (tmp_path / "o.npz").exists()


def test_an_odometry_spike_in_a_traverse_file_is_refused_where_it_is_loaded(tmp_path):
    """Reported: a traverse file (written outside vprfuse) with a 1 km one-frame spike passed ``smooth``."""
    from vprfuse.datasets.synthetic import make_pair

    pair = make_pair("office", "normal", seed=6, length_m=15.0, descriptor="sad")
    ref, qry = tmp_path / "ref.npz", tmp_path / "qry.npz"
    pair.reference.save(ref)
    odom = pair.query.odom_xyyaw.copy()
    odom[40, 0] += 1000.0
    spiked = Traverse(pair.query.times_s, odom, pair.query.gt_xyyaw, descriptors=pair.query.descriptors)
    spiked.save(qry)
    args = ["smooth", "--policy", "robust:cauchy", "--reference", str(ref), "--query", str(qry)]
    rc, _, err = _cli(*args, "--out", str(tmp_path / "out"))
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and not (tmp_path / "out").exists()
    assert f"{qry}: field 'odom_xyyaw' at row 40" in line and "max_speed = 5" in line
    assert _cli(*args, "--max-speed", "1e5", "--tolerance", "3", "--out", str(tmp_path / "out"))[0] == 0


# ---- descriptors checked for what they claim ------------------------------------------------------------------


def test_user_descriptors_of_any_scale_are_normalised_and_empty_or_constant_ones_refused(tmp_path):
    """Reported: rows scaled by 1e-30 kept at norm 1e-18; an all-zero row and identical rows passed."""
    bag = _timed_log(tmp_path / "d.bag")
    rng = np.random.default_rng(4)
    d = rng.normal(size=(N_TIMED, 32)).astype(np.float32)
    flags = ["--image-topic", "/cam", "--odom-topic", "/odom", "--gt-topic", "/gt", "--rate", "1000"]

    def extract(desc: np.ndarray, name: str) -> tuple[int, str, Path]:
        np.save(tmp_path / f"{name}.npy", desc)
        out = tmp_path / f"{name}.npz"
        rc, _, err = _cli(
            "extract", str(bag), *flags, "--descriptors-from", str(tmp_path / f"{name}.npy"), "--out", str(out)
        )
        return rc, err, out

    rc, err, out = extract(d, "plain")
    assert rc == 0, err
    plain = Traverse.load(out).descriptors
    np.testing.assert_allclose(np.linalg.norm(plain, axis=1), 1.0, rtol=1e-6)
    rc, err, out = extract(d * np.float32(1e-30), "tiny")
    assert rc == 0, err
    np.testing.assert_allclose(Traverse.load(out).descriptors, plain, atol=1e-6)  # the same directions
    zero = d.copy()
    zero[17] = 0.0
    rc, err, out = extract(zero, "zero")
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and not out.exists() and "zero.npy: field 'descriptors' row 17 is all zeros" in line
    rc, err, out = extract(np.tile(d[:1], (N_TIMED, 1)), "constant")
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and not out.exists() and f"all {N_TIMED} rows are the same descriptor" in line


# ---- output folders that cannot be mixed ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep_world(tmp_path_factory) -> dict[str, Path]:
    """A 20 m office world as bags, a one-pair sweep manifest (cheap Cauchy policy) and a finished sweep of it."""
    pytest.importorskip("distributed")
    from vprfuse.datasets.synthetic import write_world

    root = tmp_path_factory.mktemp("sweep_world")
    from vprfuse.datasets.synthetic import make_pair
    from vprfuse.integrity.training import train_monitor

    write_world(root, presets=["office"], conditions=["normal"], length_m=20.0)
    train = [make_pair("office-train", c, seed=3, length_m=20.0, descriptor="sad") for c in ("normal", "adverse")]
    monitor, _ = train_monitor([(t.reference, t.query, 1.0) for t in train], kind="threshold", progress=False)
    monitor.save(root / "thr.npz")  # every sweep needs a monitor file; a threshold one is cheap to fit
    topics = {"image": "/camera/image_raw", "odom": "/odom", "gt": "/ground_truth/odom"}
    manifest = root / "m.toml"
    manifest.write_text(
        "\n".join(
            [
                'policies = ["robust:cauchy"]',
                'modes = ["smooth"]',
                'descriptor = "sad"',
                'monitor = "thr.npz"',
                "[topics]",
                *(f'{k} = "{v}"' for k, v in topics.items()),
                "[[pairs]]",
                'name = "a"',
                'reference = "office_reference.bag"',
                'query = "office_normal_query.bag"',
                "tolerance = 1.0",
            ]
        )
        + "\n"
    )
    out = root / "sweep"
    rc, stdout, err = _cli("sweep", str(manifest), "--out", str(out), "--workers", "1")
    assert rc == 0, err
    assert stdout.splitlines()[0] == "sweep: 1 pair(s) x 1 policies x 1 mode(s) = 1 run(s)"  # said before it starts
    return {"root": root, "manifest": manifest, "out": out}


def test_a_second_writer_of_a_sweep_folder_is_refused_naming_the_first(sweep_world, tmp_path):
    """Reported: two sweeps into one folder at once both exited 0 with a mixed folder."""
    out = tmp_path / "busy"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom vprfuse.fileio import folder_lock\nwith folder_lock(sys.argv[1]):\n"
            "    print('held', flush=True)\n    time.sleep(120)\n",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        rc, _, err = _cli("sweep", str(sweep_world["manifest"]), "--out", str(out), "--workers", "1")
        (line,) = _lines(err, "vprfuse: error:")
        assert rc == 2 and f"another vprfuse run (process {holder.pid}) is writing this folder" in line
        assert [p.name for p in out.iterdir()] == [".vprfuse-lock.json"]  # nothing else was written
    finally:
        holder.kill()
        holder.wait()
    # the lock of a writer that is gone is taken over
    from vprfuse.fileio import folder_lock

    with folder_lock(out):
        assert json.loads((out / ".vprfuse-lock.json").read_text())["pid"] == os.getpid()
    assert not (out / ".vprfuse-lock.json").exists()


def test_force_keeps_user_files_and_refuses_another_subcommands_folder(sweep_world, tmp_path):
    """Reported: --force deleted the user's notes.txt and pairs/a/my_analysis.txt; a compare folder was accepted."""
    out = tmp_path / "sweep"
    shutil.copytree(sweep_world["out"], out)
    manifest = str(sweep_world["manifest"])
    (out / "notes.txt").write_text("mine")
    (out / "pairs" / "a" / "my_analysis.txt").write_text("mine too")
    for flag in ("--force", "--resume"):
        rc, _, err = _cli("sweep", manifest, "--out", str(out), flag, "--workers", "1")
        (line,) = _lines(err, "vprfuse: error:")
        assert rc == 2 and "2 file(s) the sweep did not write (notes.txt, pairs/a/my_analysis.txt)" in line
    assert (out / "notes.txt").read_text() == "mine" and (out / "pairs" / "a" / "my_analysis.txt").exists()

    # a folder of another subcommand: neither replaced by a sweep nor the other way round
    tr = tmp_path / "q.npz"
    flags = ["--image-topic", "/camera/image_raw", "--odom-topic", "/odom", "--gt-topic", "/ground_truth/odom"]
    bag = sweep_world["root"] / "office_normal_query.bag"
    assert _cli("extract", str(bag), *flags, "--descriptor", "sad", "--out", str(tr))[0] == 0
    smooth = tmp_path / "smooth"
    args = ["smooth", "--policy", "robust:cauchy", "--reference", str(tr), "--query", str(tr), "--tolerance", "1"]
    assert _cli(*args, "--out", str(smooth))[0] == 0
    rc, _, err = _cli("sweep", manifest, "--out", str(smooth), "--force", "--workers", "1")
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "written by 'vprfuse smooth', not by a sweep" in line
    rc, _, err = _cli(*args, "--out", str(sweep_world["out"]), "--force")
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "was written by 'vprfuse sweep', not 'vprfuse smooth'" in line
    # a user file in a smooth folder is not deleted by --force either
    (smooth / "notes.txt").write_text("mine")
    rc, _, err = _cli(*args, "--out", str(smooth), "--force")
    (line,) = _lines(err, "vprfuse: error:")
    assert rc == 2 and "1 file(s) vprfuse did not write (notes.txt)" in line and (smooth / "notes.txt").exists()
    (smooth / "notes.txt").unlink()
    assert _cli(*args, "--out", str(smooth), "--force")[0] == 0


def test_a_damaged_sweep_cache_entry_is_rebuilt(sweep_world, tmp_path):
    """Reported: a damaged file in traverses/ failed its pair on every rerun, --force included."""
    out = tmp_path / "sweep"
    shutil.copytree(sweep_world["out"], out)
    (cached,) = [p for p in (out / "traverses").iterdir() if p.name.startswith("office_normal_query")]
    cached.write_bytes(cached.read_bytes()[:100])
    rc, _, err = _cli("sweep", str(sweep_world["manifest"]), "--out", str(out), "--force", "--workers", "1")
    assert rc == 0, err
    assert len(Traverse.load(cached)) > 0
    record = json.loads((out / "sweep.json").read_text())
    assert record["pairs"]["a"]["status"] == "ok"


# ---- every check before the work ----------------------------------------------------------------------------------


def test_out_bag_checked_before_the_work(sweep_world, tmp_path):
    """Reported: an unwritable --out-bag gave a traceback after the run with --out written; --out X --out-bag X
    exited 2 after writing --out."""
    tr = tmp_path / "q.npz"
    flags = ["--image-topic", "/camera/image_raw", "--odom-topic", "/odom", "--gt-topic", "/ground_truth/odom"]
    bag = sweep_world["root"] / "office_normal_query.bag"
    assert _cli("extract", str(bag), *flags, "--descriptor", "sad", "--out", str(tr))[0] == 0
    args = ["smooth", "--policy", "robust:cauchy", "--reference", str(tr), "--query", str(tr), "--tolerance", "1"]
    (tmp_path / "a_file").write_text("")
    out = tmp_path / "out.bag"
    cases = [
        (tmp_path / "a_file" / "r.bag", "--out-bag"),  # its folder is a file: no one can write there
        (out, "is --out or inside it"),
        (out / "r.bag", "is --out or inside it"),
    ]
    if os.geteuid() != 0:  # root writes into a read-only folder
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        cases.append((ro / "r.bag", "cannot write in"))
    for out_bag, want in cases:
        rc, _, err = _cli(*args, "--out", str(out), "--out-bag", str(out_bag))
        (line,) = _lines(err, "vprfuse: error:")
        assert rc == 2 and line.startswith("vprfuse: error: --out-bag") and want in line, line
        assert "Traceback" not in err and not out.exists() and not out_bag.exists()


def test_a_bad_scheduler_address_is_one_line_before_anything(sweep_world, tmp_path):
    """Reported: ``sweep --scheduler "not a url"`` gave a ValueError traceback."""
    out = tmp_path / "s"
    for address, want in (
        ("not a url", "missing port number"),
        ("http://host:1", "unknown protocol 'http'"),
        ("tcp://host:99999", "a port from 1 to 65535"),
    ):
        rc, _, err = _cli("sweep", str(sweep_world["manifest"]), "--out", str(out), "--scheduler", address)
        (line,) = _lines(err, "vprfuse: error:")
        assert rc == 2 and f"--scheduler {address!r}" in line and want in line and "Traceback" not in err
        assert not out.exists()
