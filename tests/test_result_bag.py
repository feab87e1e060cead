"""Results as a bag: read back with rosbags and with evo, stamped like the query log."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from vprfuse.app.result_bag import UNKNOWN_VARIANCE, ros_name, write_result_bag
from vprfuse.errors import ConfigError
from vprfuse.fusion.core.localize import localize
from vprfuse.fusion.evaluation.simulation import simulate_log

POLICIES = ("gated+cauchy", "ekf-gated+chi2+rts", "hoq")


@pytest.fixture(scope="module")
def run():
    obs = simulate_log(120, step_m=0.5, outlier_fraction=0.2, seed=3)
    obs = dataclasses.replace(obs, times_s=obs.times_s + 1_700_000_000.123456789)  # epoch-scale stamps
    return obs, {p: localize(obs, p) for p in POLICIES}


def _messages(path: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE)
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=store) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def test_ros_names():
    assert ros_name("gated+cauchy") == "gated_cauchy"
    assert ros_name("ekf-gated+chi2+rts") == "ekf_gated_chi2_rts"
    assert ros_name("robust:cauchy") == "robust_cauchy"
    assert ros_name("2d") == "p_2d"


@pytest.mark.parametrize("suffix", [".bag", ".mcap"])
def test_bag_reads_back_with_query_stamps_and_marginals(run, tmp_path, suffix):
    from vprfuse.datasets.bags import seconds_to_ns

    obs, estimates = run
    path = write_result_bag(tmp_path / f"result{suffix}", obs, estimates)
    assert path.is_file()
    msgs = _messages(path)
    stamps = seconds_to_ns(obs.times_s)
    for policy, est in estimates.items():
        odom = msgs[f"/vprfuse/{ros_name(policy)}/odometry"]
        loc = np.flatnonzero(est.localized)
        assert len(odom) == len(loc) > 0
        recv = np.array([t for t, _ in odom])
        head = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in odom])
        np.testing.assert_array_equal(recv, stamps[loc])
        np.testing.assert_array_equal(head, stamps[loc])
        xy = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for _, m in odom])
        np.testing.assert_allclose(xy, est.xyyaw[loc, :2])
        cov = np.array([m.pose.covariance.reshape(6, 6) for _, m in odom])
        if "covariance" in est.info:  # EKF: its full planar covariance
            np.testing.assert_allclose(cov[:, 0, 0], est.info["covariance"][loc, 0, 0])
            np.testing.assert_allclose(cov[:, 0, 5], est.info["covariance"][loc, 0, 2])
        elif est.position_sigma_m is not None:
            np.testing.assert_allclose(cov[:, 0, 0], est.position_sigma_m[loc] ** 2)
            assert np.all(cov[:, 5, 5] == UNKNOWN_VARIANCE)
        else:
            assert np.all(cov[:, 0, 0] == -1.0)
        fixes = msgs[f"/vprfuse/{ros_name(policy)}/vpr_fix"]
        accepted = est.info.get("used_fix", obs.gate(est.info["gate"]))
        assert len(fixes) == int(np.sum(accepted))
        (path_msg,) = msgs[f"/vprfuse/{ros_name(policy)}/path"]
        assert len(path_msg[1].poses) == len(loc)
    probs = msgs["/vprfuse/monitor/probability"]
    assert [t for t, _ in probs] == stamps.tolist()
    np.testing.assert_allclose([m.data for _, m in probs], obs.probability, rtol=1e-6)
    (ref,) = msgs["/vprfuse/reference/path"]
    assert len(ref[1].poses) == len(obs.ref_xyyaw)
    gt = msgs["/vprfuse/ground_truth/pose"]
    assert [t for t, _ in gt] == stamps.tolist()
    np.testing.assert_allclose([[m.pose.position.x, m.pose.position.y] for _, m in gt], obs.gt_xyyaw[:, :2])
    (gt_path,) = msgs["/vprfuse/ground_truth/path"]
    assert len(gt_path[1].poses) == len(obs)


def test_a_query_without_ground_truth_has_no_ground_truth_topic(run, tmp_path):
    obs, estimates = run
    path = write_result_bag(tmp_path / "nogt.bag", dataclasses.replace(obs, gt_xyyaw=None), estimates)
    assert not any(t.startswith("/vprfuse/ground_truth/") for t in _messages(path))


@pytest.mark.parametrize("suffix", [".bag", ".mcap"])
def test_evo_reads_the_odometry(run, tmp_path, suffix):
    pytest.importorskip("evo", reason="evo is a dev dependency")
    from evo.tools import file_interface
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    obs, estimates = run
    path = write_result_bag(tmp_path / f"evo{suffix}", obs, estimates)
    policy = "gated+cauchy"
    est = estimates[policy]
    with (Reader1 if suffix == ".bag" else Reader2)(path) as reader:
        traj = file_interface.read_bag_trajectory(reader, f"/vprfuse/{ros_name(policy)}/odometry")
    loc = est.localized
    np.testing.assert_allclose(traj.timestamps, obs.times_s[loc], atol=1e-6)
    np.testing.assert_allclose(traj.positions_xyz[:, :2], est.xyyaw[loc, :2], atol=1e-9)
    with (Reader1 if suffix == ".bag" else Reader2)(path) as reader:  # the ground truth evo_ape compares against
        gt = file_interface.read_bag_trajectory(reader, "/vprfuse/ground_truth/pose")
    np.testing.assert_allclose(gt.positions_xyz[:, :2], obs.gt_xyyaw[:, :2], atol=1e-9)


def test_outputs_are_refused_before_the_work(run, tmp_path):
    obs, estimates = run
    taken = tmp_path / "taken.bag"
    taken.write_bytes(b"user data")
    with pytest.raises(ConfigError, match="already exists"):
        write_result_bag(taken, obs, estimates)
    assert taken.read_bytes() == b"user data"
    with pytest.raises(ConfigError, match="'.bag' \\(ROS1\\) or '.mcap'"):
        write_result_bag(tmp_path / "x.db3", obs, estimates)
    with pytest.raises(ConfigError, match="not a bag"):
        write_result_bag(taken, obs, estimates, force=True)  # --force replaces only a bag
    assert taken.read_bytes() == b"user data"
    ours = write_result_bag(tmp_path / "ours.mcap", obs, estimates)
    first = ours.read_bytes()
    write_result_bag(ours, obs, {"hoq": estimates["hoq"]}, force=True)
    assert ours.read_bytes() != first and ours.read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours.mcap", "taken.bag"]  # no temporaries left


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_force_never_replaces_a_recording_vprfuse_did_not_write(run, tmp_path, fmt):
    from vprfuse.datasets.bags import write_bag
    from vprfuse.datasets.synthetic import make_pair

    obs, estimates = run
    query = make_pair("office", "normal", seed=0, length_m=10).query
    written = write_bag(query, tmp_path / ("rec.bag" if fmt == "ros1" else "rec"), fmt)
    recording = next(written.glob("*.mcap")) if written.is_dir() else written  # a ROS2 bag folder holds the .mcap
    before = recording.read_bytes()
    with pytest.raises(ConfigError, match="topics vprfuse does not write"):
        write_result_bag(recording, obs, estimates, force=True)
    assert recording.read_bytes() == before


def test_force_never_follows_a_link(run, tmp_path):
    obs, estimates = run
    ours = write_result_bag(tmp_path / "ours.mcap", obs, {"hoq": estimates["hoq"]})
    (tmp_path / "link.mcap").symlink_to(ours)
    (tmp_path / "dangling.mcap").symlink_to(tmp_path / "gone.mcap")
    for name in ("link.mcap", "dangling.mcap"):
        with pytest.raises(ConfigError, match="is a symbolic link"):
            write_result_bag(tmp_path / name, obs, estimates, force=True)
    assert (tmp_path / "link.mcap").is_symlink() and not (tmp_path / "gone.mcap").exists()
