"""``vprfuse sweep`` on real Dask clusters of worker processes: tiny bag worlds, one bag damaged, a worker that dies,
an interrupted sweep resumed; every pair's rows against ``vprfuse compare`` on the same pair."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import os
import pickle
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from vprfuse.app.cli import main
from vprfuse.app.inputs import load_monitors
from vprfuse.app.manifest import load_manifest
from vprfuse.app.sweep import SWEEP_COLUMNS, prepare_input, run_pair, sweep
from vprfuse.datasets.synthetic import make_pair, write_world
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError
from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig
from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, compare_pair
from vprfuse.integrity.training import train_monitor

distributed = pytest.importorskip("distributed")

TOPICS = {"image": "/camera/image_raw", "odom": "/odom", "gt": "/ground_truth/odom"}
TOLERANCE = 0.5


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """One reference and two query bags (ROS1) on a 20 m route, a query as a traverse file, a damaged bag and a
    threshold monitor (cheap to fit; the sweep treats every monitor alike)."""
    root = tmp_path_factory.mktemp("world")
    write_world(root, presets=["office"], conditions=["normal", "adverse"], length_m=20.0)
    data = (root / "office_adverse_query.bag").read_bytes()
    (root / "damaged_query.bag").write_bytes(data[: len(data) // 2])
    flags = ["--image-topic", TOPICS["image"], "--odom-topic", TOPICS["odom"], "--gt-topic", TOPICS["gt"]]
    assert main(["extract", str(root / "office_adverse_query.bag"), *flags, "--out", str(root / "adverse.npz")]) == 0
    # both conditions: training needs wrong matches too (the normal query alone is all in tolerance)
    train = [make_pair("office-train", c, seed=3, length_m=20.0, descriptor="hog") for c in ("normal", "adverse")]
    triples = [(p.reference, p.query, TOLERANCE) for p in train]
    monitor, _ = train_monitor(triples, kind="threshold", progress=False)
    (root / "monitors").mkdir()
    monitor.save(root / "monitors" / "thr.npz")
    return root


def _manifest(root: Path, name: str, pairs: list[tuple[str, str, str]], policies: list[str], modes: list[str]) -> Path:
    lines = [
        f"policies = {json.dumps(policies)}",
        f"modes = {json.dumps(modes)}",
        'monitor = "monitors/thr.npz"',
        'descriptor = "hog"',
        "[topics]",
        *(f'{k} = "{v}"' for k, v in TOPICS.items()),
    ]
    for pair, ref, qry in pairs:
        lines += [
            "[[pairs]]",
            f'name = "{pair}"',
            f'reference = "{ref}"',
            f'query = "{qry}"',
            f"tolerance = {TOLERANCE}",
        ]
    path = root / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == SWEEP_COLUMNS
        return list(reader)


def _num(v) -> float:
    return math.nan if v in ("", None) else float(v)


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9


@pytest.fixture(scope="module")
def cluster():
    """A running scheduler with two worker processes, as ``--scheduler`` finds one; a task may kill one worker."""
    import dask

    settings = {"distributed.scheduler.allowed-failures": 1, "distributed.scheduler.worker-saturation": 1.0}
    with dask.config.set(settings):
        c = distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, dashboard_address=None, silence_logs=logging.CRITICAL
        )
    with c:
        yield c


@pytest.mark.slow
def test_two_workers_damaged_bag_rows_equal_compare_exit_4(world, tmp_path, cluster):
    policies, modes = ["ungated", "gated", "soft", "robust:cauchy", "oracle"], ["smooth", "causal"]
    pairs = [
        ("normal", "office_reference.bag", "office_normal_query.bag"),
        ("adverse", "office_reference.bag", "adverse.npz"),
        ("damaged", "office_reference.bag", "damaged_query.bag"),
    ]
    manifest = _manifest(world, "damaged", pairs, policies, modes)
    out = tmp_path / "sweep"
    assert main(["sweep", str(manifest), "--out", str(out), "--scheduler", cluster.scheduler_address]) == 4

    rows = _csv_rows(out / "results.csv")
    assert [(r["pair"], r["policy"], r["mode"]) for r in rows] == [
        (p, pol, m) for p, _, _ in pairs for pol in policies for m in modes
    ]
    run = json.loads((out / "sweep.json").read_text())
    assert run["workers"] == 2 and run["status"] == "done"
    # the reference is extracted once for its three pairs; the damaged bag leaves no traverse
    assert len(list((out / "traverses").glob("*.npz"))) == 2

    bad = [r for r in rows if r["pair"] == "damaged"]
    assert all(r["status"] == "error" and "damaged_query.bag" in r["error"] for r in bad)
    assert all(r[c] == "" for r in bad for c in METRIC_COLUMNS)
    assert not (out / "pairs" / "damaged").exists()
    assert "damaged_query.bag" in (out / "summary.md").read_text()
    assert (out / "heatmap.png").stat().st_size > 1000

    flags = ["--image-topic", TOPICS["image"], "--odom-topic", TOPICS["odom"], "--gt-topic", TOPICS["gt"]]
    for name, ref, qry in pairs[:2]:
        for mode in modes:
            cmp_out = tmp_path / f"compare-{name}-{mode}"
            args = ["compare", "--reference", str(world / ref), "--query", str(world / qry)]
            args += ["--monitor", str(world / "monitors" / "thr.npz"), "--policies", ",".join(policies)]
            args += ["--mode", mode, "--tolerance", str(TOLERANCE), *flags, "--out", str(cmp_out)]
            assert main(args) == 0
            expected = json.loads((cmp_out / "metrics.json").read_text())
            got = {r["policy"]: r for r in rows if r["pair"] == name and r["mode"] == mode}
            assert all(r["status"] == "ok" and r["error"] == "" for r in got.values())
            for policy in policies:
                for col in METRIC_COLUMNS:
                    assert _same(_num(got[policy][col]), _num(expected[policy][col])), (name, mode, policy, col)
            assert any(not math.isnan(_num(r["along_track_mean_m"])) for r in got.values())
            sweep_files = sorted(
                p.relative_to(out / "pairs" / name / mode) for p in (out / "pairs" / name / mode).rglob("*")
            )
            assert sweep_files == sorted(p.relative_to(cmp_out) for p in cmp_out.rglob("*"))


def _finished(out: Path) -> list[str]:
    """Pairs whose folder is in place (not the temporary folder a task fills before renaming it)."""
    return sorted(p.parent.name for p in (out / "pairs").glob("*/result.json") if not p.parent.name.startswith("."))


def _pair_record(out: Path, name: str) -> bytes:
    return (out / "pairs" / name / "result.json").read_bytes()


@pytest.mark.slow
def test_resume_after_an_interrupted_sweep_recomputes_nothing_that_finished(world, tmp_path, cluster):
    pairs = [
        ("normal", "office_reference.bag", "office_normal_query.bag"),
        ("adverse", "office_reference.bag", "office_adverse_query.bag"),
        ("normal-npz", "office_reference.bag", "adverse.npz"),
    ]
    manifest = _manifest(world, "resume", pairs, ["ungated", "gated"], ["smooth"])
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "vprfuse.app.cli", "sweep", str(manifest), "--out", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not _finished(out) and time.monotonic() < deadline:
            assert proc.poll() is None, "the sweep ended before it could be interrupted"
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client and its worker processes, mid-way
        proc.wait()
    done = _finished(out)
    assert 1 <= len(done) < len(pairs) and not (out / "results.csv").exists()
    leftovers = [p for p in (out / "pairs").iterdir() if p.name.startswith(".")]
    before = {name: _pair_record(out, name) for name in done}
    extracted = {str(p) for p in (out / "traverses").glob("*.npz")}

    rows = sweep(manifest, out, scheduler=cluster.scheduler_address, resume=True, progress=False)
    run = json.loads((out / "sweep.json").read_text())
    assert all(r["status"] == "ok" for r in rows) and len(rows) == 2 * len(pairs), run["pairs"]
    assert sorted(n for n, p in run["pairs"].items() if p["resumed"]) == done, (done, run["pairs"])
    assert sorted(n for n, p in run["pairs"].items() if not p["resumed"]) == sorted(
        set(n for n, *_ in pairs) - set(done)
    )
    assert all(_pair_record(out, name) == data for name, data in before.items())
    assert not any(p.exists() for p in leftovers)  # the killed run's temporary folders
    assert all(p["cached"] for p in run["inputs"].values() if p["traverse"] in extracted)

    table = (out / "results.csv").read_bytes()
    records = {name: _pair_record(out, name) for name, *_ in pairs}
    args = ["sweep", str(manifest), "--out", str(out), "--scheduler", cluster.scheduler_address, "--resume"]
    assert main(args) == 0  # every pair done: nothing recomputed, the same table
    run = json.loads((out / "sweep.json").read_text())
    assert all(p["resumed"] for p in run["pairs"].values())
    assert {name: _pair_record(out, name) for name, *_ in pairs} == records
    assert (out / "results.csv").read_bytes() == table

    # a pair that kills its worker on every attempt is marked as error; the others complete
    crash = _manifest(
        world,
        "crash",
        [*pairs[:1], ("crash", "office_reference.bag", "office_normal_query.bag")],
        ["ungated", "gated"],
        ["smooth"],
    )
    rows = sweep(crash, out, scheduler=cluster.scheduler_address, resume=True, progress=False, pair_task=_dies_on_crash)
    by_pair = {r["pair"]: r for r in rows}
    assert by_pair["normal"]["status"] == "ok"
    assert by_pair["crash"]["status"] == "error" and "died repeatedly" in by_pair["crash"]["error"]
    assert len(cluster.scheduler_info["workers"]) == 2  # Dask restarted the dead workers


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_to_the_whole_process_group_gives_one_line_and_no_worker_left(world, tmp_path, sig):
    """Issue: Ctrl-C at a terminal (SIGINT to the process group) made every Dask worker print a traceback, and a
    hang-up killed multiprocessing's resource tracker, which then printed one per semaphore."""
    pairs = [(f"p{i}", "office_reference.bag", "office_normal_query.bag") for i in range(6)]
    manifest = _manifest(world, f"group-{sig}", pairs, ["ungated", "gated"], ["smooth"])
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "vprfuse.app.cli", "sweep", str(manifest), "--out", str(out), "--workers", "2"]
    with _port_taken(8787):  # Dask's default HTTP port, often a notebook's own cluster: taking it warned
        proc = subprocess.Popen(
            cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        try:
            deadline = time.monotonic() + 300
            while not _finished(out) and time.monotonic() < deadline:
                assert proc.poll() is None, proc.stderr.read()
                time.sleep(0.1)
            os.killpg(proc.pid, sig)
            _, err = proc.communicate(timeout=120)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + sig, err
    # no traceback and no leaked-semaphore warning (a killed worker's tqdm lock, under load) from any process
    assert "Traceback" not in err and "leaked" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip() and "pair/s" not in ln and "pairs:" not in ln]
    kept = f"finished pairs are kept in {out / 'pairs'}; rerun with --resume; temporary files removed"
    assert lines == [f"vprfuse: interrupted by {signal.Signals(sig).name}; {kept}"], err
    assert not (out / "results.csv").exists() and not [p for p in (out / "pairs").iterdir() if p.name.startswith(".")]
    # the workers are stopped by the sweep's own process, not orphaned; the bound is generous for a loaded machine
    deadline = time.monotonic() + 120
    while _live_in_group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _live_in_group(proc.pid)


def test_worker_preload_leaves_no_semaphore_for_a_killed_worker_to_leak():
    """A worker's tqdm bar must not create a multiprocessing lock: the nanny may kill a slow worker, which then never
    unregisters it, and the shared resource tracker warns of a leaked semaphore at shutdown."""
    code = (
        "import multiprocessing, tqdm, tqdm.std\n"
        "multiprocessing.set_start_method('spawn')\n"  # as in a Dask worker process
        "from multiprocessing import resource_tracker as rt\n"
        "seen = []\n"
        "rt.register = lambda name, rtype: seen.append(name)\n"
        "from vprfuse.app.sweep_cluster import dask_setup\n"
        "dask_setup(None)\n"
        "for _ in tqdm.tqdm(range(3), disable=False): pass\n"
        "assert seen == [], seen\n"
        "assert not isinstance(tqdm.tqdm.get_lock(), tqdm.std.TqdmDefaultWriteLock)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    # the same bar without the preload does create one: the check above is not vacuous
    bare = code.replace("dask_setup(None)\n", "").replace("assert not isinstance", "assert isinstance")
    bare = bare.replace("assert seen == [], seen", "assert len(seen) == 1, seen")
    p = subprocess.run([sys.executable, "-c", bare], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


@contextlib.contextmanager
def _port_taken(port: int) -> Iterator[None]:
    """``port`` is in use while the block runs (by this socket, or already by something else)."""
    sock = socket.socket()
    try:
        with contextlib.suppress(OSError):
            sock.bind(("0.0.0.0", port))
            sock.listen()
        yield
    finally:
        sock.close()


def _live_in_group(pgid: int) -> list[str]:
    """Command lines of the processes of group ``pgid`` that still run (zombies not counted), from /proc."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            fields = stat.read_text().rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, pgrp, ...
            if int(fields[2]) == pgid and fields[0] != "Z":
                live.append((stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
    return live


def _dies_on_crash(pair, *args):
    """The pair task, except that the pair called "crash" ends its worker process like a segfault would."""
    if pair.name == "crash":
        os._exit(1)
    return run_pair(pair, *args)


def test_bad_manifests_fail_before_any_work(world, tmp_path):
    good = 'policies = ["ungated"]\nmonitor = "monitors/thr.npz"\ntolerance = 0.5\n'
    topics = '[topics]\nimage = "/camera/image_raw"\nodom = "/odom"\ngt = "/ground_truth/odom"\n'
    pair = '[[pairs]]\nreference = "office_reference.bag"\nquery = "office_normal_query.bag"\n'
    cases = {
        "missing query": (good + topics + pair.replace("office_normal_query", "nope"), "nope.bag: query not found"),
        "unknown policy": (good.replace('"ungated"', '"bogus"') + topics + pair, "unknown policy 'bogus'"),
        "smooth-only in causal": (
            'modes = ["causal"]\n' + good.replace('"ungated"', '"gnc"') + topics + pair,
            "smooth mode only",
        ),
        "odom topic": (good + topics.replace('odom = "/odom"\n', "") + pair, "topics.odom"),
        "reference ground truth": (good + topics.replace('gt = "/ground_truth/odom"\n', "") + pair, "topics.gt"),
        "tolerance": (good.replace("tolerance = 0.5\n", "") + topics + pair, "tolerance"),
        "monitor": (good.replace("thr.npz", "none.npz") + topics + pair, "none.npz"),
        "baseline": (good.replace('"ungated"', '"svm"') + topics + pair, "baselines"),
        "unknown key": ("polices = []\n" + good + topics + pair, "polices: unknown key"),
        "duplicate name": (good + topics + pair + pair, "names must be unique"),
        "no pairs": (good + topics, "[[pairs]]"),
        "odometry bias": ('odometry_bias = "yes"\n' + good + topics + pair, "odometry_bias: expected true or false"),
    }
    for what, (text, needle) in cases.items():
        path = world / f"bad-{what.replace(' ', '_')}.toml"
        path.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_manifest(path)
        msg = str(err.value)
        assert needle in msg and "\n" not in msg, (what, msg)
        assert msg.startswith(str(path)), msg

    path = world / "bad-many.toml"
    path.write_text(good.replace('"ungated"', '"bogus"') + topics + pair.replace("office_normal_query", "nope"))
    with pytest.raises(ConfigError, match=r"\(and 1 more problem\)"):
        load_manifest(path)
    out = tmp_path / "never"
    p = subprocess.run(
        [sys.executable, "-m", "vprfuse.app.cli", "sweep", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert lines[0].startswith(f"vprfuse: error: {path}: ") and "(and 1 more problem)" in lines[0]
    assert not out.exists()


def test_manifest_paths_are_relative_to_it_and_pairs_override(world):
    text = (
        'policies = ["ungated", "gated"]\nmodes = ["smooth", "causal"]\nmonitor = "monitors/thr.npz"\n'
        'tolerance = 0.5\nrate_hz = 5.0\n[topics]\nimage = "/camera/image_raw"\nodom = "/odom"\n'
        'gt = "/ground_truth/odom"\n'
        '[[pairs]]\nreference = "office_reference.bag"\nquery = "adverse.npz"\ntolerance = 1.5\n'
        '[[pairs]]\nname = "other"\nreference = "office_reference.bag"\nquery = "office_normal_query.bag"\n'
        'descriptor = "sad"\ntopics = { odom = "/wheels" }\n'
    )
    (world / "sub").mkdir(exist_ok=True)
    path = world / "sub" / "ok.toml"
    path.write_text(
        text.replace('"office', '"../office').replace('"adverse', '"../adverse').replace('"monitors', '"../monitors')
    )
    m = load_manifest(path)
    a, b = m.pairs
    assert m.policies == ("ungated", "gated") and m.modes == ("smooth", "causal")
    assert a.name == "adverse" and a.tolerance_m == 1.5 and not a.query.is_bag
    assert Path(a.query.path) == (world / "adverse.npz").resolve() and a.query.label == "../adverse.npz"
    assert a.reference.settings["rate_hz"] == 5.0 and a.reference.settings["descriptor"] == "hog"
    assert b.tolerance_m == 0.5 and b.query.settings["descriptor"] == "sad"
    assert b.query.settings["odom_topic"] == "/wheels" and b.query.settings["image_topic"] == TOPICS["image"]
    assert all(len(pickle.dumps(p)) < 2048 for p in m.pairs)  # a task carries paths and settings, not data


def test_manifest_extraction_settings_follow_the_config_file_schema(world):
    """A manifest's rate_hz / max_speed take the values a --config file's [extract] takes, no more, no fewer."""
    base = (
        'policies = ["ungated"]\nmonitor = "monitors/thr.npz"\ntolerance = 0.5\n{extra}\n'
        '[topics]\nimage = "/camera/image_raw"\nodom = "/odom"\ngt = "/ground_truth/odom"\n'
        '[[pairs]]\nreference = "office_reference.bag"\nquery = "office_normal_query.bag"\n'
    )
    path = world / "limits.toml"
    path.write_text(base.format(extra="max_speed = inf\nmax_yaw_rate = inf"))  # inf: no limit, as in [extract]
    assert load_manifest(path).pairs[0].reference.settings["max_speed"] == math.inf
    path.write_text(base.format(extra="rate_hz = 2000.0"))
    with pytest.raises(ConfigError, match=r"rate_hz.*at most 1000 Hz"):
        load_manifest(path)


def test_manifest_run_settings_reach_every_pair_and_its_key(world, tmp_path):
    """odometry_bias / standardise_candidates: as compare's flags, recorded, and part of the resume key."""
    policies, modes = ["gated+cauchy", "topo"], ["causal"]
    path = _manifest(world, "settings", [("adverse", "office_reference.bag", "adverse.npz")], policies, modes)
    path.write_text("odometry_bias = true\nstandardise_candidates = true\n" + path.read_text())
    m = load_manifest(path)
    assert m.odometry_bias is True and m.standardise_candidates is True
    (pair,) = m.pairs
    ref, qry = (prepare_input(s, str(tmp_path / "cache")) for s in (pair.reference, pair.query))
    plain = run_pair(pair, ref, qry, m.policies, m.modes, str(tmp_path / "plain"), False)
    biased = run_pair(pair, ref, qry, m.policies, m.modes, str(tmp_path / "biased"), False, True, True)
    record = json.loads((tmp_path / "biased" / "adverse" / "causal" / "run.json").read_text())
    assert record["odometry_bias"] is True and record["standardise_candidates"] is True
    keys = [json.loads((tmp_path / d / "adverse" / "result.json").read_text())["key"] for d in ("plain", "biased")]
    assert keys[0] != keys[1]  # --resume never takes one for the other
    expected = compare_pair(
        Traverse.load(ref.path),
        Traverse.load(qry.path),
        load_monitors(pair.monitor),
        pair.tolerance_m,
        policies,
        modes,
        standardise=True,
        config=LocalizerConfig(graph=GraphConfig(odometry_bias=True)),
    )["causal"].table()
    for row in biased["rows"]:
        assert _same(row["along_track_mean_m"], expected[row["policy"]]["along_track_mean_m"]), row
    # gated+cauchy does not estimate the bias by default: the setting changed its answer
    before, after = ({r["policy"]: r for r in run["rows"]}["gated+cauchy"] for run in (plain, biased))
    assert before["along_track_mean_m"] != after["along_track_mean_m"]


def test_out_folder_of_someone_else_or_an_earlier_sweep(world, tmp_path):
    manifest = _manifest(
        world, "out", [("normal", "office_reference.bag", "office_normal_query.bag")], ["ungated"], ["smooth"]
    )
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("mine")
    assert main(["sweep", str(manifest), "--out", str(theirs)]) == 2
    assert sorted(p.name for p in theirs.iterdir()) == ["notes.txt"]
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "sweep.json").write_text("{}")
    assert main(["sweep", str(manifest), "--out", str(earlier)]) == 2
    # a user's own sweep.json does not make the folder vprfuse's: --resume and --force leave it alone
    (earlier / "results.csv").write_text("my,results\n")
    for flag in ("--resume", "--force"):
        assert main(["sweep", str(manifest), "--out", str(earlier), flag]) == 2
    assert (earlier / "sweep.json").read_text() == "{}" and (earlier / "results.csv").read_text() == "my,results\n"
    assert sorted(p.name for p in earlier.iterdir()) == ["results.csv", "sweep.json"]
    assert (
        main(
            ["sweep", str(manifest), "--out", str(tmp_path / "x"), "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"]
        )
        == 2
    )
