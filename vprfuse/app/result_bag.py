"""Localization results as a ROS bag, stamped like the query log so that it plays in sync with the original.

Topics (``<policy>`` is the policy name made a valid ROS name, :func:`ros_name`: ``gated+cauchy`` ->
``gated_cauchy``), all in frame ``map``:

``/vprfuse/<policy>/odometry``
    ``nav_msgs/Odometry`` per localized query frame (child ``base_link``); pose covariance from the estimate's
    marginals: the EKF's full (x, y, yaw) covariance, else ``position_sigma_m``\\ ² on x and y with yaw unknown
    (:data:`UNKNOWN_VARIANCE`). Frames without an estimate (before a causal policy's first fix, HoQ before its
    first verified match) are left out.
``/vprfuse/<policy>/vpr_fix``
    ``geometry_msgs/PoseStamped``: the matched reference pose of every fix the policy accepted.
``/vprfuse/<policy>/path``
    ``nav_msgs/Path`` of the whole estimate, one message at the first query stamp.
``/vprfuse/monitor/probability``
    ``std_msgs/Float32`` per query frame: the primary monitor's probability that the match is within tolerance.
``/vprfuse/reference/path``
    ``nav_msgs/Path`` of the reference route, one message at the first query stamp.
``/vprfuse/ground_truth/pose``
    ``geometry_msgs/PoseStamped`` per query frame with ground truth: the pose every policy is scored against
    (``evo_ape bag2 run.mcap /vprfuse/ground_truth/pose /vprfuse/<policy>/odometry``); absent without ground truth.
``/vprfuse/ground_truth/path``
    ``nav_msgs/Path`` of the same poses, one message at the first query stamp.

Receive and header stamps are the query image stamps (``VPRObservations.times_s``, integer ns). ``.bag`` gives
ROS1, ``.mcap`` a ROS2 MCAP file (one file, as ``ros2 bag`` and evo read it).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from vprfuse.datasets.bags import ODOMETRY, PATH, POSE_STAMPED, open_writer, seconds_to_ns
from vprfuse.errors import ConfigError, VprfuseError
from vprfuse.fileio import atomic_file
from vprfuse.fusion.core.observations import Estimate, VPRObservations

__all__ = [
    "BAG_SUFFIXES",
    "UNKNOWN_VARIANCE",
    "accepted_fixes",
    "check_result_bag_path",
    "ros_name",
    "write_result_bag",
]

#: Output suffix -> bag format.
BAG_SUFFIXES = {".bag": "ros1", ".mcap": "ros2-mcap"}
#: Variance written for a pose component the estimate does not know (yaw without the EKF), rad².
UNKNOWN_VARIANCE = 1e6
FLOAT32 = "std_msgs/msg/Float32"
FRAME = "map"


def ros_name(policy: str) -> str:
    """A valid ROS graph-name token for a policy name: ``[A-Za-z0-9_]``, not starting with a digit."""
    token = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", policy)).strip("_")
    if not token or token[0].isdigit():
        token = f"p_{token}"
    return token


#: First bytes of the two formats: ``--force`` replaces only a bag.
_MAGIC = (b"#ROSBAG V2.0\n", b"\x89MCAP0\r\n")


def check_result_bag_path(path: str | os.PathLike[str], force: bool = False, inputs: Sequence[str] = ()) -> Path:
    """The output bag path checked before any work: a known suffix, and free; ``force`` replaces only a bag file
    (by its magic bytes) whose every topic is vprfuse's (``/vprfuse/...``) and that is not one of the run's
    ``inputs``."""
    p = Path(path)
    if p.suffix not in BAG_SUFFIXES:
        raise ConfigError(f"--out-bag {p}: expected a '.bag' (ROS1) or '.mcap' (ROS2) file name")
    if p.is_dir():
        raise ConfigError(f"--out-bag {p}: is a folder; expected a file name")
    if p.exists() or p.is_symlink():
        if not force:
            raise ConfigError(f"--out-bag {p}: already exists; choose another name or pass --force")
        if p.is_symlink():
            raise ConfigError(
                f"--out-bag {p}: is a symbolic link; --force never replaces a link (or what it points to)"
            )
        if any(os.path.exists(i) and os.path.samefile(p, i) for i in inputs):
            raise ConfigError(f"--out-bag {p}: is an input of this run; --force never replaces an input")
        with open(p, "rb") as fh:
            head = fh.read(16)
        if not any(head.startswith(m) for m in _MAGIC):
            raise ConfigError(f"--out-bag {p}: exists and is not a bag; --force replaces only a bag file")
        foreign = _foreign_topics(p)
        if foreign:
            raise ConfigError(
                f"--out-bag {p}: exists and holds topics vprfuse does not write ({', '.join(foreign[:3])}); --force "
                "replaces only a result bag of vprfuse's (every topic under /vprfuse/)"
            )
    return p


def _foreign_topics(path: Path) -> list[str]:
    """The topics of the bag at ``path`` that are not vprfuse's (``["<it cannot be read>"]`` when it cannot be
    opened, ``["<no topics>"]`` for an empty one)."""
    from vprfuse.datasets.bags.reader import open_bag

    try:
        with open_bag(path) as bag:
            topics = sorted(bag.reader.topics)
    except VprfuseError:
        return ["<it cannot be read>"]
    return [t for t in topics if not t.startswith("/vprfuse/")] or ([] if topics else ["<no topics>"])


def _covariances(est: Estimate) -> np.ndarray | None:
    """(N, 3, 3) pose covariances of the estimate, or None when it has no marginals."""
    cov = est.info.get("covariance")
    if cov is not None:
        return np.asarray(cov, dtype=np.float64)
    if est.position_sigma_m is None:
        return None
    var = np.asarray(est.position_sigma_m, dtype=np.float64) ** 2
    out = np.zeros((len(var), 3, 3))
    out[:, 0, 0] = out[:, 1, 1] = var
    out[:, 2, 2] = UNKNOWN_VARIANCE
    return out


def accepted_fixes(obs: VPRObservations, est: Estimate) -> np.ndarray:
    """Frames whose VPR fix the policy took: the EKF's ``used_fix``, else the verdicts of its gate."""
    used = est.info.get("used_fix")
    if used is not None:
        return np.asarray(used, dtype=bool)
    return obs.gate(str(est.info.get("gate", "vpr")), est.mode)


def _write(w, obs: VPRObservations, estimates: Mapping[str, Estimate], stamps: list[int]) -> None:
    b = w.build
    first = stamps[0]
    ref = w.add_topic("/vprfuse/reference/path", PATH)
    ref_stamps = [first] * len(obs.ref_xyyaw)  # the reference has its own times; the route is what matters here
    w.write(ref, first, b.path(0, first, FRAME, ref_stamps, obs.ref_xyyaw))
    if obs.gt_xyyaw is not None:
        gt_pose = w.add_topic("/vprfuse/ground_truth/pose", POSE_STAMPED)
        gt_path = w.add_topic("/vprfuse/ground_truth/path", PATH)
        has_gt = np.flatnonzero(np.isfinite(obs.gt_xyyaw).all(axis=1))
        w.write(gt_path, first, b.path(0, first, FRAME, [stamps[i] for i in has_gt], obs.gt_xyyaw[has_gt]))
        for i in has_gt.tolist():
            w.write(gt_pose, stamps[i], b.pose_stamped(i, stamps[i], FRAME, obs.gt_xyyaw[i]))
    if obs.probability is not None:
        prob = w.add_topic("/vprfuse/monitor/probability", FLOAT32)
        for ns, p in zip(stamps, obs.probability.tolist(), strict=True):
            w.write(prob, ns, b.types[FLOAT32](data=float(p)))
    match_xyyaw = obs.match_xyyaw
    for policy, est in estimates.items():
        ns_topic = f"/vprfuse/{ros_name(policy)}"
        odom = w.add_topic(f"{ns_topic}/odometry", ODOMETRY)
        fix = w.add_topic(f"{ns_topic}/vpr_fix", POSE_STAMPED)
        path = w.add_topic(f"{ns_topic}/path", PATH)
        loc = np.asarray(est.localized, dtype=bool) & np.isfinite(est.xyyaw).all(axis=1)
        idx = np.flatnonzero(loc)
        w.write(path, first, b.path(0, first, FRAME, [stamps[i] for i in idx], est.xyyaw[idx]))
        cov = _covariances(est)
        accepted = accepted_fixes(obs, est)
        for i, ns in enumerate(stamps):
            if accepted[i]:
                w.write(fix, ns, b.pose_stamped(i, ns, FRAME, match_xyyaw[i]))
            if loc[i]:
                c = None if cov is None or not np.isfinite(cov[i]).all() else cov[i]
                msg = b.odometry(i, ns, FRAME, est.xyyaw[i], covariance=c)
                if c is None:
                    msg.pose.covariance[0] = -1.0  # ROS: covariance unknown
                w.write(odom, ns, msg)


def write_result_bag(
    path: str | os.PathLike[str], obs: VPRObservations, estimates: Mapping[str, Estimate], force: bool = False
) -> Path:
    """Write the estimates of one or more policies on one query log as a bag (topics in the module docstring).

    Parameters
    ----------
    path : path-like
        ``.bag`` (ROS1) or ``.mcap`` (ROS2 MCAP); written whole or not at all.
    obs : VPRObservations
        The query log the estimates were made from (stamps, matches, monitor probability, reference route).
    estimates : mapping of str to Estimate
        Policy name -> its estimate over ``obs``.
    force : bool
        Replace an existing ``path``.

    Raises
    ------
    ConfigError
        Bad suffix, existing path without ``force``, two policies with the same ROS name, or an estimate whose
        length is not the log's.
    """
    p = check_result_bag_path(path, force)
    names = [ros_name(k) for k in estimates]
    if len(set(names)) != len(names):
        raise ConfigError(f"--out-bag: policies {list(estimates)} give clashing ROS names {names}")
    for k, est in estimates.items():
        if len(est) != len(obs):
            raise ConfigError(f"policy {k!r}: estimate has {len(est)} frames, the query log {len(obs)}")
    stamps = seconds_to_ns(obs.times_s).tolist()
    fmt = BAG_SUFFIXES[p.suffix]
    if fmt == "ros1":
        with open_writer(p, fmt, overwrite=force) as w:
            _write(w, obs, estimates, stamps)
        return p
    # ROS2: rosbags writes a bag folder; keep only its MCAP file, which carries schemas and channels itself
    with atomic_file(p) as tmp_file:
        folder = tmp_file.parent / "bag"  # atomic_file's private folder: removed with it, swept after a crash
        with open_writer(folder, fmt) as w:
            _write(w, obs, estimates, stamps)
        (mcap,) = folder.glob("*.mcap")
        os.replace(mcap, tmp_file)
    return p
