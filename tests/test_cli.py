"""The ``vprfuse`` command line end to end on bags written here, with topic names the library never assumes."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vprfuse.app.cli import main
from vprfuse.datasets.bags import BagTopics, write_bag
from vprfuse.datasets.synthetic import make_pair
from vprfuse.datasets.traverse import Traverse
from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS

TOPICS = BagTopics(image="/robot/front_cam/image", odom="/wheels/odometry", gt="/mocap/odom")


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    """A training pair as ROS1 raw images, a test pair as ROS2 mcap compressed images, a query as ROS2 sqlite."""
    root = tmp_path_factory.mktemp("bags")
    train = make_pair("office-train", "normal", seed=3, length_m=25.0)
    test = make_pair("office", "adverse", seed=4, length_m=25.0)
    out = {
        "train_ref": write_bag(train.reference, root / "train_ref.bag", format="ros1", topics=TOPICS),
        "train_qry": write_bag(train.query, root / "train_qry.bag", format="ros1", topics=TOPICS),
        "ref": write_bag(
            test.reference, root / "ref_mcap", format="ros2-mcap", topics=TOPICS, image_format="compressed"
        ),
        "qry": write_bag(test.query, root / "qry_sqlite", format="ros2-sqlite", topics=TOPICS),
    }
    return out


def _pair(reference, query, monitor) -> list[str]:
    return ["--reference", str(reference), "--query", str(query), "--monitor", str(monitor)]


def _topic_flags() -> list[str]:
    return ["--image-topic", TOPICS.image, "--odom-topic", TOPICS.odom, "--gt-topic", TOPICS.gt]


@pytest.fixture(scope="module")
def extracted(bags, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("npz")
    out = {}
    for name, bag in bags.items():
        out[name] = root / f"{name}.npz"
        rc = main(
            ["extract", str(bag), *_topic_flags(), "--descriptor", "hog", "--tolerance", "0.5", "--out", str(out[name])]
        )
        assert rc == 0
    return out


@pytest.fixture(scope="module")
def monitor(extracted, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mon") / "mlp.npz"
    rc = main(
        [
            "train",
            "--pair",
            str(extracted["train_ref"]),
            str(extracted["train_qry"]),
            "--tolerance",
            "0.5",
            "--preset",
            "paper",
            "--epochs",
            "3",
            "--out",
            str(path),
        ]
    )
    assert rc == 0
    return path


def test_inspect_lists_topics_and_suggests_mapping(bags, capsys):
    assert main(["inspect", str(bags["ref"])]) == 0
    out = capsys.readouterr().out
    assert TOPICS.image in out and "CompressedImage" in out
    assert f"--image-topic {TOPICS.image}" in out and f"--odom-topic {TOPICS.odom}" in out


def test_extract_writes_traverse_with_descriptors(extracted):
    tr = Traverse.load(extracted["qry"])
    assert tr.descriptors is not None and tr.descriptors.dtype == np.float32
    assert tr.gt_xyyaw is not None and len(tr) > 100
    assert tr.metadata["tolerance_m"] == 0.5


def test_smooth_warns_when_a_least_squares_policy_rejects_its_fix_model(extracted, monitor, tmp_path, capsys):
    """ungated on the adverse office pair: many wrong fixes, one warning line; the oracle's fixes fit, no warning."""
    shares = {}
    for policy in ("ungated", "oracle", "robust:cauchy"):
        out = tmp_path / policy.replace(":", "_")
        assert (
            main(["smooth", *_pair(extracted["ref"], extracted["qry"], monitor), "--policy", policy, "--out", str(out)])
            == 0
        )
        err = capsys.readouterr().err
        shares[policy] = json.loads((out / "metrics.json").read_text())["solver"]["fixes_outside_bound"]
        warned = [line for line in err.splitlines() if "of its fixes lie outside" in line]
        if policy == "ungated":
            assert shares[policy] > 0.1 and len(warned) == 1
            assert warned[0].startswith(f"vprfuse: warning: ungated: {shares[policy]:.0%} of its fixes")
        else:
            assert not warned  # the oracle fits; a robust kernel discounts wrong fixes by design
    assert shares["oracle"] <= 0.02 < shares["robust:cauchy"]


def test_smooth_writes_every_output(extracted, monitor, tmp_path):
    out = tmp_path / "run"
    rc = main(
        [
            "smooth",
            *_pair(extracted["ref"], extracted["qry"], monitor),
            "--policy",
            "gated",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    tum = np.loadtxt(out / "trajectory.tum")
    assert tum.shape[1] == 8 and len(tum) > 0
    frames = np.genfromtxt(out / "frames.csv", delimiter=",", names=True)
    assert len(frames) == len(Traverse.load(extracted["qry"]))
    assert {"match_index", "probability", "accepted", "along_track_error_m"} <= set(frames.dtype.names)
    metrics = json.loads((out / "metrics.json").read_text())["metrics"]
    assert metrics["along_track_mean_m"] >= 0
    assert (out / "figures" / "trajectory.png").stat().st_size > 1000


def test_smooth_with_standardised_candidates_records_them(extracted, monitor, tmp_path):
    runs = {}
    for flag in ([], ["--standardise-candidates"]):
        out = tmp_path / ("std" if flag else "raw")
        args = ["smooth", *_pair(extracted["ref"], extracted["qry"], monitor), "--policy", "topo", "--out", str(out)]
        assert main([*args, *flag]) == 0
        runs[bool(flag)] = json.loads((out / "metrics.json").read_text())
    assert runs[False]["metadata"]["candidates"] == "raw"
    assert runs[True]["metadata"]["candidates"] == "standardised"
    assert np.isfinite(runs[True]["metrics"]["along_track_mean_m"])


def test_odometry_bias_flag_reaches_the_causal_graph_and_metrics_json(extracted, monitor, tmp_path):
    runs = {}
    for flag in ([], ["--odometry-bias"]):
        out = tmp_path / ("bias" if flag else "plain")
        args = ["smooth", *_pair(extracted["ref"], extracted["qry"], monitor), "--policy", "gated+cauchy"]
        assert main([*args, "--mode", "causal", "--out", str(out), *flag]) == 0
        runs[bool(flag)] = json.loads((out / "metrics.json").read_text())
    assert "odometry_bias" not in runs[False]["solver"]
    assert set(runs[True]["solver"]["odometry_bias"]) == {"scale", "heading_rate_rad_per_m"}
    out = tmp_path / "cmp"
    args = ["compare", *_pair(extracted["ref"], extracted["qry"], monitor), "--policies", "oracle,gated"]
    assert main([*args, "--mode", "causal", "--odometry-bias", "--out", str(out)]) == 0
    assert json.loads((out / "run.json").read_text())["odometry_bias"] is True
    solver = json.loads((out / "metrics.json").read_text())["oracle"]["solver"]
    assert set(solver["odometry_bias"]) == {"scale", "heading_rate_rad_per_m"}


def test_compare_reads_bags_directly(bags, monitor, tmp_path, capsys):
    """compare on the raw bags (no extract step) with the topic flags; a table and metrics.json per policy."""
    out = tmp_path / "cmp"
    policies = "ungated,gated,hoq-reference,ekf-gated"
    rc = main(
        [
            "compare",
            *_pair(bags["ref"], bags["qry"], monitor),
            "--policies",
            policies,
            "--tolerance",
            "0.5",
            *_topic_flags(),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    table = capsys.readouterr().out
    assert "| ungated |" in table and "| hoq-reference |" in table
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == set(policies.split(","))
    for m in metrics.values():
        assert set(METRIC_COLUMNS) <= set(m)
    # the graph policies carry the fix-model check: a share of their fixes
    for p in ("ungated", "gated"):
        assert 0.0 <= metrics[p]["solver"]["fixes_outside_bound"] <= 1.0
    assert "fixes_outside_bound" not in metrics["hoq-reference"]["solver"]
    for fig in ("error_along_path", "trajectories", "error_cdf", "monitor_pr"):
        assert (out / "figures" / f"{fig}.png").exists()
    assert len(list((out / "trajectories").glob("*.tum"))) == 4


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vprfuse.app.cli", *args], capture_output=True, text=True)


def test_user_errors_exit_2_with_one_line(bags, extracted, monitor, tmp_path):
    ref, qry = str(extracted["ref"]), str(extracted["qry"])
    cases = [
        (["inspect", str(tmp_path / "missing.bag")], "not"),
        (
            [
                "extract",
                str(bags["qry"]),
                "--image-topic",
                "/nope",
                "--odom-topic",
                TOPICS.odom,
                "--out",
                str(tmp_path / "x.npz"),
            ],
            "/nope",
        ),
        (
            [
                "smooth",
                *_pair(ref, qry, tmp_path / "none.npz"),
                "--out",
                str(tmp_path / "o"),
            ],
            "monitor",
        ),
        (["smooth", *_pair(ref, qry, monitor), "--out", str(tmp_path)], "exists"),
        (
            [
                "smooth",
                *_pair(ref, qry, monitor),
                "--policy",
                "bogus",
                "--out",
                str(tmp_path / "o2"),
            ],
            "bogus",
        ),
    ]
    for args, needle in cases:
        p = _run(args)
        assert p.returncode == 2, (args, p.stderr)
        errors = [ln for ln in p.stderr.splitlines() if ln.startswith("vprfuse: error:")]
        assert len(errors) == 1 and "Traceback" not in p.stderr, p.stderr
        assert needle in errors[0]
    assert not (tmp_path / "o").exists() and not (tmp_path / "o2").exists()


def test_monitor_trained_on_another_descriptor_is_a_user_error(bags, monitor, tmp_path):
    """The 192 statistics have one width for every descriptor, so the monitor file must say what it was fed."""
    sad = {}
    for name in ("ref", "qry"):
        sad[name] = tmp_path / f"{name}_sad.npz"
        assert main(["extract", str(bags[name]), *_topic_flags(), "--descriptor", "sad", "--out", str(sad[name])]) == 0
    p = _run(
        [
            "smooth",
            *_pair(sad["ref"], sad["qry"], monitor),
            "--tolerance",
            "0.5",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert p.returncode == 2, p.stderr
    assert "trained on 'hog'" in p.stderr and "--descriptor hog" in p.stderr
    assert not (tmp_path / "o").exists()


def test_reference_without_ground_truth_is_a_user_error(extracted, monitor, tmp_path):
    tr = Traverse.load(extracted["ref"])
    tr.gt_xyyaw = None
    path = tr.save(tmp_path / "ref_nogt.npz")
    p = _run(
        [
            "smooth",
            *_pair(path, extracted["qry"], monitor),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert p.returncode == 2 and "ground-truth" in p.stderr


def test_version_and_help():
    p = _run(["--version"])
    assert p.returncode == 0 and "vprfuse" in p.stdout
    for cmd in ("inspect", "extract", "train", "smooth", "compare", "experiment", "demo"):
        p = _run([cmd, "--help"])
        assert p.returncode == 0 and "usage" in p.stdout


def test_experiment_2_prints_the_paper_tables(extracted, monitor, tmp_path, capsys):
    out = tmp_path / "exp2"
    rc = main(
        [
            "experiment",
            "2",
            "--set",
            str(extracted["ref"]),
            str(extracted["qry"]),
            "0.5",
            "--monitor",
            str(monitor),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "Precision (%)" in text and "Ours" in text and "VPR" in text
    tables = json.loads((out / "tables.json").read_text())
    rows = {r["metric"]: r for r in tables["tables_II_III"]}
    assert rows["Recall (%)"]["vpr"] == pytest.approx(100.0)


def test_topics_from_a_toml_config(bags, tmp_path):
    cfg = tmp_path / "topics.toml"
    cfg.write_text(
        f'[topics]\nimage = "{TOPICS.image}"\nodom = "{TOPICS.odom}"\ngt = "{TOPICS.gt}"\n'
        '[extract]\ndescriptor = "sad"\nrate_hz = 5.0\n'
    )
    out = tmp_path / "cfg.npz"
    assert main(["extract", str(bags["qry"]), "--config", str(cfg), "--out", str(out)]) == 0
    tr = Traverse.load(out)
    assert tr.metadata["descriptor"] == "sad" and tr.descriptors.shape[1] == 2048
    assert np.median(np.diff(tr.times_s)) == pytest.approx(0.2, abs=0.02)
    bad = tmp_path / "bad.toml"
    bad.write_text("[topics\n")
    p = _run(["extract", str(bags["qry"]), "--config", str(bad), "--out", str(tmp_path / "b.npz")])
    assert p.returncode == 2 and "not valid TOML" in p.stderr


def test_causal_compare_refuses_gnc_before_any_work(extracted, monitor, tmp_path):
    p = _run(
        [
            "compare",
            *_pair(extracted["ref"], extracted["qry"], monitor),
            "--mode",
            "causal",
            "--policies",
            "gated,gnc",
            "--out",
            str(tmp_path / "c"),
        ]
    )
    assert p.returncode == 2 and "runs in smooth mode only" in p.stderr
    assert "VPR matching" not in p.stderr


def test_smooth_and_compare_write_a_result_bag(extracted, monitor, tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from vprfuse.datasets.bags import seconds_to_ns

    bag = tmp_path / "result.mcap"
    run = [*_pair(extracted["ref"], extracted["qry"], monitor), "--tolerance", "0.5"]
    rc = main(["compare", *run, "--policies", "gated+cauchy,hoq", "--out", str(tmp_path / "c"), "--out-bag", str(bag)])
    assert rc == 0
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
        stamps = [t for c, t, _ in reader.messages() if c.topic == "/vprfuse/gated_cauchy/odometry"]
    qry = Traverse.load(extracted["qry"])
    assert stamps == seconds_to_ns(qry.times_s).tolist()  # batch smoothing localizes every frame
    assert {"/vprfuse/hoq/odometry", "/vprfuse/monitor/probability", "/vprfuse/reference/path"} <= set(topics)
    # an existing bag is refused before any work, and left as it was
    taken = tmp_path / "taken.bag"
    taken.write_bytes(b"mine")
    rc = main(["smooth", *run, "--out", str(tmp_path / "s"), "--out-bag", str(taken)])
    assert rc == 2 and taken.read_bytes() == b"mine" and not (tmp_path / "s").exists()
    assert main(["smooth", *run, "--out", str(tmp_path / "s"), "--out-bag", str(tmp_path / "x.txt")]) == 2
    assert main(["smooth", *run, "--out", str(tmp_path / "s"), "--out-bag", str(taken), "--force"]) == 2
    assert taken.read_bytes() == b"mine"  # --force replaces only a bag
    assert main(["smooth", *run, "--out", str(tmp_path / "s"), "--out-bag", str(bag), "--force"]) == 0


def test_train_auto_selects_reports_candidates_and_baselines_are_checked(extracted, monitor, tmp_path, capsys):
    out = tmp_path / "auto.npz"
    pair_args = ["--pair", str(extracted["train_ref"]), str(extracted["train_qry"])]
    pair_args += ["--pair", str(extracted["ref"]), str(extracted["qry"])]
    args = ["train", *pair_args, "--tolerance", "0.5", "--layout", "48,odo", "--alpha", "1", "--epochs", "1,2"]
    assert main([*args, "--target-precision", "0.9", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "leave one pair out (2 pairs)" in text and "layout    odo" in text and "target precision 0.9" in text
    from vprfuse.integrity.monitor import load_monitor

    mon = load_monitor(out)
    assert len(mon.training_report["candidates"]) == 4 and mon.training_context["descriptor"] == "hog"
    assert mon.threshold == pytest.approx(mon.training_report["calibration"]["threshold"])
    # --baseline svm=<an MLP file> is not an SVM
    p = _run(
        ["smooth", *_pair(extracted["ref"], extracted["qry"], monitor), "--baseline", f"svm={out}"]
        + ["--policy", "svm", "--out", str(tmp_path / "s")]
    )
    assert p.returncode == 2 and "needs a 'svm' monitor" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "s").exists()
    # one-class training data: every match "in tolerance" at 100 m
    p = _run(["train", *pair_args[:3], "--tolerance", "100", "--out", str(tmp_path / "one.npz")])
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("vprfuse: error:")]
    assert p.returncode == 2 and len(errors) == 1 and "0 out" in errors[0] and "Traceback" not in p.stderr
    assert not (tmp_path / "one.npz").exists()


def test_allow_unrecorded_monitor_reaches_smooth_and_compare(extracted, monitor, tmp_path):
    from vprfuse.integrity.monitor import load_monitor

    bare = load_monitor(monitor)
    bare.training_context = {}  # as a monitor file from before the descriptor was recorded
    bare_path = bare.save(tmp_path / "bare.npz")
    for cmd in ("smooth", "compare"):
        args = [
            cmd,
            *_pair(extracted["ref"], extracted["qry"], bare_path),
            "--policies" if cmd == "compare" else "--policy",
        ]
        args += ["gated"]
        refused = _run([*args, "--out", str(tmp_path / f"{cmd}-refused")])
        assert refused.returncode == 2 and "no record of the descriptor" in refused.stderr, refused.stderr
        assert main([*args, "--out", str(tmp_path / f"{cmd}-ok"), "--allow-unrecorded-monitor"]) == 0


def test_mistakes_found_in_review_are_refused_before_any_matching(extracted, monitor, tmp_path, tmp_path_factory):
    ref, qry = extracted["ref"], extracted["qry"]
    config = tmp_path_factory.mktemp("config") / "c.toml"
    config.write_text('[extract]\ndescriptor = "foo"\n')
    cases = [
        (["smooth", *_pair(ref, qry, monitor), "--policy", "svm", "--out", str(tmp_path / "a")], "--baseline svm="),
        (["compare", *_pair(ref, qry, monitor), "--policies", "gated,np", "--out", str(tmp_path / "b")], "np baseline"),
        (["train", "--pair", str(ref), str(qry), "--layout", "foo", "--out", str(tmp_path / "m.npz")], "'foo'"),
        (
            ["train", "--pair", str(ref), str(qry), "--target-precision", "1", "--out", str(tmp_path / "n.npz")],
            "below 1",
        ),
        # the flag (or the config key) is named, not an API argument
        (["smooth", *_pair(ref, qry, monitor), "--policy", "bogus", "--out", str(tmp_path / "c")], "--policy: unknown"),
        (
            ["compare", *_pair(ref, qry, monitor), "--policies", "gated,bogus", "--out", str(tmp_path / "d")],
            "--policies: unknown policy 'bogus'",
        ),
        (
            ["smooth", *_pair(ref, qry, monitor), "--descriptor", "foo", "--out", str(tmp_path / "e")],
            "argument --descriptor: expected one of the descriptors cnn, hog, sad, got 'foo'",
        ),
        (
            ["smooth", *_pair(ref, qry, monitor), "--config", str(config), "--out", str(tmp_path / "f")],
            f"{config}: [extract] descriptor is 'foo'; expected one of the descriptors",
        ),
    ]
    for args, needle in cases:
        p = _run(args)
        errors = [ln for ln in p.stderr.splitlines() if ln.startswith("vprfuse: error:")]
        assert p.returncode == 2 and len(errors) == 1 and needle in errors[0], (args, p.stderr)
        assert "VPR matching" not in p.stderr and "Traceback" not in p.stderr
    assert not any(tmp_path.iterdir())


def test_experiments_refuse_a_query_that_cannot_be_scored(extracted, monitor, tmp_path):
    from vprfuse.datasets.traverse import Traverse

    qry = Traverse.load(extracted["qry"])
    still = dataclasses.replace(qry, odom_xyyaw=np.repeat(qry.odom_xyyaw[:1], len(qry), axis=0))
    still.save(tmp_path / "still.npz")
    for number in ("1", "2"):
        p = _run(["experiment", number, "--set", str(extracted["ref"]), str(tmp_path / "still.npz"), "0.5",
                  "--monitor", str(monitor), "--out", str(tmp_path / f"e{number}")])  # fmt: skip
        assert p.returncode == 2 and "no frame is evaluated" in p.stderr and "VPR matching" not in p.stderr, p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["still.npz"]
