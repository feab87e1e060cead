"""A new user's first hour with their own bags: the README's commands run, and the messages say what to do."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from vprfuse.datasets.bags import BagTopics, write_bag
from vprfuse.datasets.synthetic import make_pair
from vprfuse.fusion.app.cli import main
from vprfuse.fusion.core.policies import get_policy, policy_set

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
