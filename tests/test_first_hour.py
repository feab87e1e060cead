"""A new user's first hour with their own bags: the README's commands run, and the messages say what to do."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from vprfuse.app.cli import main
from vprfuse.datasets.bags import BagTopics, write_bag
from vprfuse.datasets.synthetic import make_pair
from vprfuse.fusion.core.policies import get_policy, policy_set
from vprfuse.integrity.matching import ground_truth

TOPICS = BagTopics(image="/camera/image_raw/compressed", odom="/odom", gt="/ground_truth")


@pytest.fixture(scope="module")
def traverses(tmp_path_factory) -> dict[str, Path]:
    """A small pair as traverse files: the query with and without ground truth."""
    root = tmp_path_factory.mktemp("npz")
    pair = make_pair("office", "adverse", seed=4, length_m=25.0, descriptor="hog")
    out = {"ref": pair.reference.save(root / "ref.npz"), "qry": pair.query.save(root / "qry.npz")}
    out["qry_nogt"] = dataclasses.replace(pair.query, gt_xyyaw=None).save(root / "qry_nogt.npz")
    return out


def test_compare_needs_no_monitor_when_no_chosen_policy_reads_one(traverses, tmp_path):
    out = tmp_path / "cmp"
    argv = ["compare", "--reference", str(traverses["ref"]), "--query", str(traverses["qry"])]
    rc = main([*argv, "--policies", "ungated,robust:cauchy,oracle", "--tolerance", "0.5", "--out", str(out)])
    assert rc == 0
    assert set(json.loads((out / "metrics.json").read_text())) == {"ungated", "robust:cauchy", "oracle"}


def test_a_policy_that_reads_the_monitor_without_one_is_one_line(traverses, tmp_path, capsys):
    argv = ["compare", "--reference", str(traverses["ref"]), "--query", str(traverses["qry"])]
    rc = main([*argv, "--policies", "ungated,gated", "--tolerance", "0.5", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "'gated' read the integrity monitor; give --monitor" in err and "ungated" in err
    assert not (tmp_path / "x").exists()


def test_compare_on_a_query_without_ground_truth_runs_and_says_what_it_skipped(traverses, tmp_path, capsys):
    out = tmp_path / "nogt"
    argv = ["compare", "--reference", str(traverses["ref"]), "--query", str(traverses["qry_nogt"])]
    rc = main([*argv, "--tolerance", "0.5", "--out", str(out), "--allow-unscored"])
    err = capsys.readouterr().err
    assert rc == 0
    expected = [
        p
        for p in policy_set("compare", "smooth")
        if not get_policy(p).needs_monitor and not get_policy(p).needs_query_ground_truth
    ]
    assert list(json.loads((out / "metrics.json").read_text())) == expected
    assert "no --monitor given: skipping" in err and "gated" in err
    assert "the query has no ground truth: skipping oracle" in err
    assert not (out / "ground_truth.tum").exists()  # nothing to score against, so none is written
    frames = np.genfromtxt(out / "frames.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert len(frames) == len(expected) * int(np.sum(frames["policy"] == expected[0]))


def test_an_oracle_asked_for_on_a_query_without_ground_truth_is_one_line(traverses, tmp_path, capsys):
    argv = ["compare", "--reference", str(traverses["ref"]), "--query", str(traverses["qry_nogt"])]
    rc = main([*argv, "--policies", "ungated,oracle", "--tolerance", "0.5", "--out", str(tmp_path / "y")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "no ground truth, which 'oracle' need; drop them from --policies or extract the query with --gt-topic" in err


def test_a_folder_of_ros1_bags_is_named_as_such(tmp_path, capsys):
    pair = make_pair("office", "normal", seed=1, length_m=12.0)
    folder = tmp_path / "logs"
    folder.mkdir()
    write_bag(pair.reference, folder / "run1.bag", format="ros1", topics=TOPICS)
    write_bag(pair.query, folder / "run2.bag", format="ros1", topics=TOPICS)
    assert main(["inspect", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "a folder of 2 ROS1 bag file(s) (run1.bag, run2.bag), not a ROS2 bag folder; give one .bag" in err


def test_every_wrong_topic_flag_is_reported_at_once_with_did_you_mean(tmp_path, capsys):
    pair = make_pair("office", "normal", seed=1, length_m=12.0)
    bag = write_bag(pair.reference, tmp_path / "run1.bag", format="ros1", topics=TOPICS)
    flags = ["--image-topic", "/camera/image_raw", "--odom-topic", "/odometry", "--gt-topic", "/ground_truth"]
    assert main(["extract", str(bag), *flags, "--out", str(tmp_path / "r.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "image topic '/camera/image_raw' not in the bag (did you mean '/camera/image_raw/compressed'?)" in err
    assert "odom topic '/odometry' not in the bag (did you mean '/odom'?)" in err
    assert "ground_truth" not in err.split("the bag's topics")[0]  # the right flag is not blamed


# ---- NavSatFix ground truth: one datum for a reference and its query ----------------------------------------------

DATUM = (-27.47, 153.03, 40.0)  # (lat deg, lon deg, alt m) of the synthetic map frame's origin
GNSS_TOPICS = BagTopics(image=None, odom="/odom", gt="/gps/fix", descriptor="/vpr/descriptor")
GNSS_FLAGS = ["--odom-topic", "/odom", "--gt-topic", "/gps/fix", "--descriptor-topic", "/vpr/descriptor"]


@pytest.fixture(scope="module")
def gnss_drives(tmp_path_factory) -> dict:
    """Two drives of one route with NavSatFix ground truth, the query starting 30 m along it, each extracted on its
    own (so each is metres about its own first fix), with the pose-truth pair they came from."""
    root = tmp_path_factory.mktemp("gnss")
    pair = make_pair("office", "normal", seed=3, length_m=70.0, descriptor="hog")
    start = int(np.searchsorted(pair.query.gt_arclength_m, 30.0))
    query = pair.query.subset(slice(start, None))
    out = {"ref_truth": pair.reference, "qry_truth": query}
    for name, tr in (("ref", pair.reference), ("qry", query)):
        bag = write_bag(tr, root / f"{name}.bag", format="ros1", topics=GNSS_TOPICS, gt_datum=DATUM)
        assert main(["extract", str(bag), *GNSS_FLAGS, "--out", str(root / f"{name}.npz")]) == 0
        out[name], out[f"{name}_bag"] = root / f"{name}.npz", bag
    return out


def test_navsatfix_drives_starting_30_m_apart_share_the_reference_datum_and_get_the_right_labels(gnss_drives):
    from vprfuse.datasets.gt_frame import datum_of, share_ground_truth_frame
    from vprfuse.datasets.traverse import Traverse
    from vprfuse.integrity.training import label_pair

    ref, qry = Traverse.load(gnss_drives["ref"]), Traverse.load(gnss_drives["qry"])
    assert ref.metadata["gt_datum"]["source"] == qry.metadata["gt_datum"]["source"] == "first fix"
    # each about its own first fix: the query's frame starts ~30 m from the reference's
    offset = gnss_drives["qry_truth"].gt_xyyaw[0, :2] - gnss_drives["ref_truth"].gt_xyyaw[0, :2]
    assert np.linalg.norm(offset) > 20.0
    np.testing.assert_allclose(qry.gt_xyyaw[0, :2], 0.0, atol=1e-6)

    shared = share_ground_truth_frame(ref, qry)
    assert shared.metadata["gt_datum"]["source"] == "reference"
    assert datum_of(shared) == datum_of(ref)
    np.testing.assert_allclose(shared.gt_xyyaw[0, :2], offset, atol=2e-3)

    tol = 1.0
    want = label_pair(gnss_drives["ref_truth"], gnss_drives["qry_truth"], tol, layouts=("distance",)).labels
    shared_lm = label_pair(ref, shared, tol, layouts=("distance",))
    got = shared_lm.labels
    # each drive about its own first fix, as the query was read: most labels would be wrong
    trap = ground_truth(qry.gt_xyyaw[:, :2], ref.gt_xyyaw[:, :2], shared_lm.matches.match_index, tol).labels
    assert want.mean() > 0.5  # the drives are matchable at all
    np.testing.assert_array_equal(got, want)
    assert (trap != want).mean() > 0.5
    # the training path shares the frame itself
    np.testing.assert_array_equal(label_pair(ref, qry, tol, layouts=("distance",)).labels, want)

    # a query bag read about the reference's datum gives the same frame as re-expressing the extracted one
    from vprfuse.datasets.bags import read_traverse

    direct = read_traverse(
        gnss_drives["qry_bag"],
        None,
        "/odom",
        gt_topic="/gps/fix",
        descriptor_topic="/vpr/descriptor",
        datum=datum_of(ref),
    )
    assert direct.metadata["gt_datum"]["source"] == "given"
    np.testing.assert_allclose(direct.gt_xyyaw[:, :2], shared.gt_xyyaw[:, :2], atol=2e-3)


def test_oracle_on_navsatfix_drives_30_m_apart_localizes_every_frame(gnss_drives, tmp_path):
    out = tmp_path / "oracle"
    argv = ["smooth", "--reference", str(gnss_drives["ref_bag"]), "--query", str(gnss_drives["qry_bag"])]
    assert main([*argv, *GNSS_FLAGS, "--policy", "oracle", "--tolerance", "1.0", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())["metrics"]
    assert metrics["ape_rmse_m"] < 0.5  # each about its own first fix, it was tens of metres
    assert metrics["localized_fraction"] == 1.0


def test_navsatfix_reference_with_pose_truth_query_is_refused_in_one_line(gnss_drives, tmp_path, capsys):
    bag = write_bag(gnss_drives["qry_truth"], tmp_path / "q.bag", format="ros1", topics=GNSS_TOPICS)  # Odometry GT
    argv = ["compare", "--reference", str(gnss_drives["ref"]), "--query", str(bag), *GNSS_FLAGS]
    rc = main([*argv, "--policies", "ungated", "--tolerance", "1.0", "--out", str(tmp_path / "x")])
    lines = [ln for ln in capsys.readouterr().err.split("\n") if "vprfuse" in ln]  # not the reading bars
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("vprfuse: error: ")
    err = lines[0]
    assert "cannot share one frame" in err and "NavSatFix" in err and "Odometry" in err
    assert not (tmp_path / "x").exists()


def test_datum_flag_sets_the_frame_and_a_bad_one_is_one_line(gnss_drives, tmp_path, capsys):
    from vprfuse.datasets.traverse import Traverse

    out = tmp_path / "q.npz"
    argv = ["extract", str(gnss_drives["qry_bag"]), *GNSS_FLAGS, "--out", str(out)]
    assert main([*argv, "--datum", f"{DATUM[0]},{DATUM[1]}"]) == 0
    tr = Traverse.load(out)
    assert tr.metadata["gt_datum"]["source"] == "given"
    np.testing.assert_allclose(tr.gt_xyyaw[:, :2], gnss_drives["qry_truth"].gt_xyyaw[:, :2], atol=2e-3)
    capsys.readouterr()
    assert main([*argv, "--datum", "91,0", "--force"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--datum: expected latitude in [-90, 90]" in err


# ---- --help and usage errors answer before the heavy imports -----------------------------------------------------


@pytest.mark.parametrize("argv", [["--help"], [], ["compare"], ["smooth", "--policy"], ["extract", "x.bag"]])
def test_help_and_usage_errors_import_no_numerical_library(argv):
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from vprfuse.app.cli import main\n"
        f"rc = main({argv!r})\n"
        "heavy = sorted(m for m in ('numpy', 'torch', 'gtsam', 'rosbags', 'matplotlib', 'scipy') if m in sys.modules)\n"
        "print('RC', rc, 'HEAVY', ','.join(heavy))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    last = done.stdout.strip().splitlines()[-1]
    assert last.startswith("RC 0" if argv in (["--help"], []) else "RC 2"), (done.stdout, done.stderr)
    assert last.endswith("HEAVY"), f"{argv}: imported {last.split('HEAVY')[1]}"


def test_compare_help_still_lists_the_default_policies(capsys):
    from vprfuse.fusion.core.policies import policy_set

    assert main(["compare", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default: {', '.join(policy_set('compare'))})".replace("- ", "-") in text.replace("- ", "-")


# ---- figures a newcomer can read -----------------------------------------------------------------------------------


def test_a_panel_draws_at_most_six_policies_chosen_by_role():
    from vprfuse.app import plots

    names = list(policy_set("demo"))
    assert len(names) > plots.MAX_PANEL_CURVES
    scores = {n: float(i) for i, n in enumerate(reversed(names))}  # later policies score better
    chosen = plots.choose_by_role(names, scores)
    assert len(chosen) == plots.MAX_PANEL_CURVES
    roles = [plots.policy_role(n) for n in chosen]
    assert chosen[-1] == "oracle" and roles.count("oracle") == 1
    assert {"ungated", "gated"} <= set(chosen)  # the pair a comparison is about leads its role
    assert 2 <= roles.count("baseline") <= 3 and 2 <= roles.count("monitor") <= 3
    assert chosen == sorted(
        chosen, key=lambda n: (["baseline", "monitor", "other", "oracle"].index(plots.policy_role(n)), names.index(n))
    )
    assert plots.choose_by_role(["ungated", "oracle"]) == ["ungated", "oracle"]
    colours = plots.role_colours(chosen)
    assert colours["oracle"] == "#000000" and len(set(colours.values())) == len(chosen)
    assert plots.policy_role("gated: mean 0.1 m") == "monitor" and plots.policy_role("my label") == "other"


def test_coverage_is_said_where_a_policy_localizes_fewer_than_all_frames():
    from vprfuse.app import plots

    assert plots.with_coverage("gated", 1.0) == "gated"
    assert plots.with_coverage("gated", 0.53) == "gated (localizes 53% of frames)"
    assert plots.with_coverage("gated", 0.49, "evaluated frames") == "gated (localizes 49% of evaluated frames)"
    assert plots.with_coverage("nr", 0.0) == "nr (no estimate)"


def test_comparison_figures_are_written_with_verdicts_and_partial_coverage(tmp_path):
    from vprfuse.app import plots

    rng = np.random.default_rng(0)
    n = 200
    along = np.linspace(0, 20, n)
    errs = {p: np.abs(rng.normal(0, 0.3, n)) for p in policy_set("demo")}
    errs["gated"][: n // 2] = np.nan  # localizes half the frames
    errs["nr"][:] = np.nan  # localizes none
    ok = rng.random(n) < 0.6
    acc = ok & (rng.random(n) < 0.5)
    out = plots.plot_error_along_path(tmp_path / "a.png", along, errs, 0.5, accepted=acc, in_tolerance=ok)
    cdf = plots.plot_error_cdf(tmp_path / "c.png", errs, 0.5, evaluated={p: along > 2 for p in errs})
    rel = plots.plot_reliability(tmp_path / "r.png", {"m": (rng.random(n), ok)})
    pr = plots.plot_precision_recall(tmp_path / "p.png", rng.random(n), ok, {"nr": np.zeros(n, bool)}, accepted=acc)
    for f in (out, cdf, rel, pr):
        assert f.stat().st_size > 10_000


def test_ground_truth_frames_a_pair_can_and_cannot_share():
    from vprfuse.datasets.gt_frame import reexpress_about, share_ground_truth_frame
    from vprfuse.datasets.traverse import Traverse
    from vprfuse.errors import DataError

    n = 20
    gt = np.c_[np.arange(n, dtype=float), np.zeros(n), np.zeros(n)]  # 1 m steps due east

    def traverse(meta: dict) -> Traverse:
        return Traverse(np.arange(n) * 0.1, gt.copy(), gt.copy(), metadata=meta)

    navsat = {"topics": {"gt": {"name": "/fix", "type": "sensor_msgs/msg/NavSatFix"}}}
    here = {**navsat, "gt_datum": {"lat_deg": DATUM[0], "lon_deg": DATUM[1], "alt_m": 0.0, "source": "first fix"}}
    ref = traverse(here)
    same = traverse(dict(here))
    assert share_ground_truth_frame(ref, same) is same  # one datum: nothing to do
    poses = traverse({"topics": {"gt": {"name": "/gt", "type": "nav_msgs/msg/Odometry"}}})
    plain = traverse({})
    assert share_ground_truth_frame(poses, plain) is plain  # pose types are taken as they are
    with pytest.raises(DataError, match="cannot share one frame.*Odometry"):
        share_ground_truth_frame(ref, poses)
    with pytest.raises(DataError, match="metadata.gt_datum' is missing"):
        share_ground_truth_frame(ref, traverse(navsat))  # a NavSatFix traverse from before datums were recorded
    # a datum 100 m east: the same places are 100 m further west of it, the heading still due east
    east = reexpress_about(np.array([[100.0, 0.0, 0.0]]), DATUM, DATUM)
    np.testing.assert_allclose(east, [[100.0, 0.0, 0.0]], atol=1e-6)
    from vprfuse.datasets.bags.convert.navsatfix import local_enu_to_geodetic

    lat, lon, alt = local_enu_to_geodetic(np.array([100.0]), np.array([0.0]), DATUM)[0]
    moved = reexpress_about(gt, DATUM, (lat, lon, alt))
    np.testing.assert_allclose(moved[:, 0], gt[:, 0] - 100.0, atol=2e-3)
    np.testing.assert_allclose(moved[:, 1:], 0.0, atol=1e-3)
