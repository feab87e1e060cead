"""Bag logs in and out (datasets/bags/): round trips through real rosbags writers/readers, sampling, real bags,
and every kind of bad input."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from vprfuse.datasets import bags
from vprfuse.datasets.bags import traverse_reader
from vprfuse.datasets.descriptors import l2_normalise
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import BagError, ConfigError, DataError, VprfuseError

T0_S = 1_714_741_164.0  # epoch-scale stamps, where float seconds cannot hold nanoseconds
NS = 1_000_000_000
TS1 = get_typestore(Stores.ROS1_NOETIC)
TS2 = get_typestore(Stores.ROS2_HUMBLE)


def _bag_path(tmp_path: Path, name: str, fmt: str) -> Path:
    return tmp_path / (f"{name}.bag" if fmt == "ros1" else name)


def _traverse(n: int = 30, colour: bool = False, seed: int = 0) -> Traverse:
    rng = np.random.default_rng(seed)
    times = T0_S + np.arange(n) * 0.1 + rng.uniform(-2e-4, 2e-4, n)  # a 10 Hz camera with a little jitter
    shape = (n, 24, 32, 3) if colour else (n, 24, 32)
    # odometry a plausible random walk (read_traverse refuses implausible steps); ground truth anything at all
    walk = rng.normal(0, 50, 2) + np.cumsum(rng.normal(0, 0.05, (n, 2)), axis=0)
    heading = _wrap(rng.uniform(-math.pi, math.pi) + np.cumsum(rng.normal(0, 0.05, n)))
    return Traverse(
        times_s=times,
        odom_xyyaw=np.c_[walk, heading],
        gt_xyyaw=np.c_[rng.normal(0, 50, (n, 2)), rng.uniform(-math.pi, math.pi, n)],
        descriptors=l2_normalise(rng.normal(size=(n, 16))),  # descriptors read from a bag are of unit norm
        images=rng.integers(0, 256, shape, dtype=np.uint8),
        metadata={"descriptor": "testdesc"},
    )


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


# ---- a tiny message kit for bags the tests write with rosbags directly -------------------------------------------


class Kit:
    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = TS1 if ros1 else TS2
        self.t = self.ts.types

    def header(self, stamp_ns: int, frame: str = "f") -> object:
        kw = {
            "stamp": self.t["builtin_interfaces/msg/Time"](sec=stamp_ns // NS, nanosec=stamp_ns % NS),
            "frame_id": frame,
        }
        if self.ros1:
            kw["seq"] = 0
        return self.t["std_msgs/msg/Header"](**kw)

    def pose(self, x: float, y: float, yaw: float) -> object:
        t = self.t
        return t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )

    def odom(self, stamp_ns: int, x: float, y: float, yaw: float, cov: np.ndarray | None = None) -> object:
        t = self.t
        cov = np.zeros(36) if cov is None else np.asarray(cov, dtype=np.float64)
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return t["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, "odom"),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(x, y, yaw), covariance=cov),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
            ),
        )

    def pose_stamped(self, stamp_ns: int, x: float, y: float, yaw: float) -> object:
        return self.t["geometry_msgs/msg/PoseStamped"](header=self.header(stamp_ns), pose=self.pose(x, y, yaw))

    def pose_cov(self, stamp_ns: int, x: float, y: float, yaw: float, cov: np.ndarray) -> object:
        t = self.t
        return t["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=self.header(stamp_ns, "map"),
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(x, y, yaw), covariance=cov),
        )

    def image(self, stamp_ns: int, encoding: str, h: int, w: int, step: int, data: np.ndarray, big: int = 0) -> object:
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(stamp_ns, "cam"),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=big,
            step=step,
            data=np.asarray(data, dtype=np.uint8).reshape(-1),
        )

    def mono(self, stamp_ns: int, img: np.ndarray) -> object:
        return self.image(stamp_ns, "mono8", img.shape[0], img.shape[1], img.shape[1], img)

    def compressed(self, stamp_ns: int, data: bytes, fmt: str = "png") -> object:
        return self.t["sensor_msgs/msg/CompressedImage"](
            header=self.header(stamp_ns, "cam"), format=fmt, data=np.frombuffer(data, dtype=np.uint8).copy()
        )

    def imu(self, stamp_ns: int) -> object:
        t = self.t
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return t["sensor_msgs/msg/Imu"](
            header=self.header(stamp_ns, "imu"),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=zero,
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=zero,
            linear_acceleration_covariance=np.zeros(9),
        )

    def navsat(self, stamp_ns: int, lat: float, lon: float, alt: float, status: int = 0) -> object:
        t = self.t
        return t["sensor_msgs/msg/NavSatFix"](
            header=self.header(stamp_ns, "gps"),
            status=t["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=lat,
            longitude=lon,
            altitude=alt,
            position_covariance=np.zeros(9),
            position_covariance_type=0,
        )


def write_messages(path: Path, fmt: str, entries: list[tuple[str, str, int, object]]) -> Path:
    """Write (topic, msgtype, receive_ns, msg) entries with the real rosbags writers."""
    ros1 = fmt == "ros1"
    ts = TS1 if ros1 else TS2
    if ros1:
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        conns = {}
        for topic, msgtype, recv, msg in entries:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            data = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conns[topic], recv, data)
    return path


ODOM_T = "nav_msgs/msg/Odometry"
IMAGE_T = "sensor_msgs/msg/Image"


# ---- round trips -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", bags.FORMATS)
@pytest.mark.parametrize("image_format", bags.IMAGE_FORMATS)
@pytest.mark.parametrize("colour", [False, True], ids=["mono", "bgr"])
def test_round_trip_is_exact(tmp_path, fmt, image_format, colour):
    tr = _traverse(colour=colour)
    topics = bags.BagTopics(descriptor="/vpr/descriptor")
    p = bags.write_bag(tr, _bag_path(tmp_path, "log", fmt), format=fmt, topics=topics, image_format=image_format)
    assert sorted(x.name for x in tmp_path.iterdir()) == [p.name]  # no temporary left behind

    info = bags.inspect(p)
    assert info.storage == fmt
    kinds = {t: i.msgtype for t, i in info.topics.items()}
    assert kinds == {
        "/camera/image_raw": bags.COMPRESSED_IMAGE if image_format == "compressed" else bags.IMAGE,
        "/odom": ODOM_T,
        "/ground_truth/odom": ODOM_T,
        "/vpr/descriptor": bags.FLOAT32_ARRAY,
    }
    assert all(i.count == 30 for i in info.topics.values())

    # header stamps and receive times are the traverse's stamps to the nanosecond
    want_ns = bags.seconds_to_ns(tr.times_s)
    msgs = list(bags.iter_messages(p, ["/camera/image_raw"]))
    assert [m.stamp_ns for m in msgs] == want_ns.tolist()
    assert [m.recv_ns for m in msgs] == want_ns.tolist()
    np.testing.assert_array_equal(bags.read_poses(p, "/odom").stamps_ns, want_ns)

    for rate in (None, 10.0):  # a 10 Hz log sampled at 10 Hz keeps every frame
        back = bags.read_traverse(
            p,
            "/camera/image_raw",
            "/odom",
            gt_topic="/ground_truth/odom",
            descriptor_topic="/vpr/descriptor",
            rate_hz=rate,
        )
        assert len(back) == 30
        np.testing.assert_array_equal(back.times_s, tr.times_s)  # bitwise
        np.testing.assert_array_equal(back.odom_xyyaw[:, :2], tr.odom_xyyaw[:, :2])
        np.testing.assert_array_equal(back.gt_xyyaw[:, :2], tr.gt_xyyaw[:, :2])
        assert np.abs(_wrap(back.odom_xyyaw[:, 2] - tr.odom_xyyaw[:, 2])).max() < 1e-14
        assert np.abs(_wrap(back.gt_xyyaw[:, 2] - tr.gt_xyyaw[:, 2])).max() < 1e-14
        assert back.images.dtype == np.uint8
        np.testing.assert_array_equal(back.images, tr.images)
        assert back.descriptors.dtype == np.float32
        np.testing.assert_array_equal(back.descriptors, tr.descriptors)
        assert back.metadata["descriptor"] == "testdesc"
        assert back.metadata["storage"] == fmt
        assert back.metadata["rate_hz"] == rate
        assert back.metadata["topics"]["image"]["type"] == kinds["/camera/image_raw"]


def test_seconds_and_nanoseconds_convert_exactly():
    rng = np.random.default_rng(1)
    t = T0_S + rng.uniform(0, 1e5, 1000)
    ns = bags.seconds_to_ns(t)
    np.testing.assert_array_equal(bags.ns_to_seconds(ns), t)
    # nearest nanosecond, checked with exact integer arithmetic
    from fractions import Fraction

    for ti, ni in zip(t[:50].tolist(), ns[:50].tolist(), strict=True):
        assert abs(Fraction(ti) * NS - ni) <= Fraction(1, 2)


def test_write_refuses_to_overwrite_and_replaces_when_asked(tmp_path):
    p = bags.write_bag(_traverse(n=10), tmp_path / "a.bag")
    with pytest.raises(VprfuseError, match="already exists.*overwrite=True"):
        bags.write_bag(_traverse(n=5), p)
    bags.write_bag(_traverse(n=5), p, overwrite=True)
    assert bags.inspect(p).topics["/odom"].count == 5
    d = bags.write_bag(_traverse(n=10), tmp_path / "b", format="ros2-mcap")
    bags.write_bag(_traverse(n=4), d, format="ros2-mcap", overwrite=True)
    assert bags.inspect(d).topics["/odom"].count == 4
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.bag", "b"]


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = bags.MessageBuilder.odometry

    def failing(self, *args):
        calls["n"] += 1
        if calls["n"] > 10:
            raise KeyboardInterrupt
        return original(self, *args)

    monkeypatch.setattr(bags.MessageBuilder, "odometry", failing)
    with pytest.raises(KeyboardInterrupt):
        bags.write_bag(_traverse(n=30), tmp_path / "x", format="ros2-sqlite")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", bags.FORMATS)
def test_bags_are_written_through_the_atomic_helper(tmp_path, monkeypatch, fmt):
    """While a bag is written only vprfuse.fileio's temporary sibling exists; the bag appears whole at the end."""
    from vprfuse.fileio import temp_prefix

    seen: list[list[str]] = []
    original = bags.MessageBuilder.odometry

    def watching(self, *args):
        seen.append(sorted(x.name for x in tmp_path.iterdir()))
        return original(self, *args)

    monkeypatch.setattr(bags.MessageBuilder, "odometry", watching)
    p = bags.write_bag(_traverse(n=3), _bag_path(tmp_path, "w", fmt), format=fmt)
    assert all(len(names) == 1 and names[0].startswith(temp_prefix(p.name)) for names in seen)
    assert sorted(x.name for x in tmp_path.iterdir()) == [p.name]
    if fmt != "ros1":  # the storage file is named after the bag, as ROS 2 does
        assert sorted(x.name for x in p.iterdir()) == sorted(
            ["metadata.yaml", p.name + (".db3" if "sqlite" in fmt else ".mcap")]
        )
    assert bags.inspect(p).topics["/odom"].count == 3


def test_errors_say_which_kind_of_mistake(tmp_path, small_bag):
    """Bag problems are BagError, bad fields DataError, bad argument values ConfigError."""
    with pytest.raises(BagError, match="not found"):
        bags.inspect(tmp_path / "none.bag")
    with pytest.raises(BagError, match="not in the bag"):
        bags.read_traverse(small_bag, "/camera/image_raw", "/nope")
    with pytest.raises(ConfigError, match="rate_hz"):
        bags.read_traverse(small_bag, "/camera/image_raw", "/odom", rate_hz=0)
    with pytest.raises(ConfigError, match="format"):
        bags.write_bag(_traverse(n=3), tmp_path / "a.bag", format="ros3")
    with pytest.raises(DataError, match="strictly increasing") as err:
        bags.sample_indices(np.array([0, 5, 5]), 10.0)
    assert not isinstance(err.value, BagError)


def test_the_generic_writer_and_its_builders(tmp_path):
    """open_writer + MessageBuilder write PoseStamped, Path and Odometry (with covariance) that read back."""
    poses = np.c_[np.linspace(0, 2, 6), np.linspace(0, 1, 6), np.linspace(0, 0.5, 6)]
    stamps = [3 * NS + i * 100_000_000 for i in range(6)]
    cov = np.diag([0.1, 0.2, 0.03])
    for fmt in bags.FORMATS:
        with bags.open_writer(_bag_path(tmp_path, f"w_{fmt}", fmt), fmt) as w:
            ps, path, od = (
                w.add_topic(t, m) for t, m in (("/p", bags.POSE_STAMPED), ("/path", bags.PATH), ("/o", ODOM_T))
            )
            for i, ns in enumerate(stamps):
                w.write(ps, ns, w.build.pose_stamped(i, ns, "map", poses[i]))
                w.write(od, ns, w.build.odometry(i, ns, "map", poses[i], cov))
            w.write(path, stamps[-1], w.build.path(0, stamps[-1], "map", stamps, poses))
        p = _bag_path(tmp_path, f"w_{fmt}", fmt)
        got = bags.read_poses(p, "/p")
        np.testing.assert_allclose(got.xyyaw, poses, atol=1e-12)
        np.testing.assert_array_equal(got.stamps_ns, stamps)
        np.testing.assert_array_equal(bags.read_poses(p, "/o").covariance, np.broadcast_to(cov, (6, 3, 3)))
        (msg,) = [m.msg for m in bags.iter_messages(p, ["/path"])]
        assert [q.pose.position.x for q in msg.poses] == poses[:, 0].tolist()
        assert [q.header.stamp.nanosec for q in msg.poses] == [s % NS for s in stamps]
        with pytest.raises(ConfigError, match="already exists"), bags.open_writer(p, fmt):
            pass


def test_streams_left_out_when_topic_is_none(tmp_path):
    tr = _traverse(n=8)
    p = bags.write_bag(tr, tmp_path / "o.bag", topics=bags.BagTopics(image=None, gt=None))
    assert list(bags.inspect(p).topics) == ["/odom"]
    back = bags.read_traverse(p, None, "/odom", rate_hz=None)
    np.testing.assert_array_equal(back.odom_xyyaw[:, :2], tr.odom_xyyaw[:, :2])
    assert back.images is None and back.gt_xyyaw is None and back.descriptors is None


# ---- sampling ----------------------------------------------------------------------------------------------------


def test_sampling_keeps_every_frame_of_an_exact_10hz_camera():
    t = T0_S + np.arange(200) * 0.1  # exactly 10 Hz in float seconds
    # the pitfall is real in these stamps: a strict float "> 0.1 s" test drops frames
    naive, last = [0], t[0]
    for i in range(1, len(t)):
        if t[i] - last > 0.1:
            naive.append(i)
            last = t[i]
    assert len(naive) < 150
    np.testing.assert_array_equal(bags.sample_indices(bags.seconds_to_ns(t), 10.0), np.arange(200))
    # and on integer nanoseconds exactly 100 ms apart (equality, not "more than")
    exact = 1_000 * NS + np.arange(50, dtype=np.int64) * 100_000_000
    np.testing.assert_array_equal(bags.sample_indices(exact, 10.0), np.arange(50))


def test_sampling_decimates_faster_cameras_and_none_keeps_all():
    s30 = 5 * NS + np.round(np.arange(90) * (NS / 30)).astype(np.int64)
    np.testing.assert_array_equal(bags.sample_indices(s30, 10.0), np.arange(0, 90, 3))
    s20 = 5 * NS + np.arange(40, dtype=np.int64) * 50_000_000
    np.testing.assert_array_equal(bags.sample_indices(s20, 10.0), np.arange(0, 40, 2))
    np.testing.assert_array_equal(bags.sample_indices(s20, 2.0), np.arange(0, 40, 10))
    np.testing.assert_array_equal(bags.sample_indices(s20, None), np.arange(40))
    # a frame 10 ms early is not taken (the tolerance is 10 % of the period, and the test is "more than")
    early = np.array([0, 90_000_000, 200_000_000, 290_000_001], dtype=np.int64)
    np.testing.assert_array_equal(bags.sample_indices(early, 10.0), [0, 2, 3])
    # a real 10 Hz camera with +-4 ms stamp jitter keeps every frame
    jitter = 5 * NS + np.arange(300, dtype=np.int64) * 100_000_000
    jitter += np.random.default_rng(2).integers(-4_000_000, 4_000_000, 300)
    np.testing.assert_array_equal(bags.sample_indices(jitter, 10.0), np.arange(300))
    with pytest.raises(VprfuseError, match="strictly increasing"):
        bags.sample_indices(np.array([0, 5, 5]), 10.0)
    with pytest.raises(VprfuseError, match="rate_hz"):
        bags.sample_indices(s20, 0.0)


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_rows_interpolate_the_messages_around_the_image(tmp_path, fmt):
    kit = Kit(fmt == "ros1")
    base = 100 * NS
    img = np.zeros((4, 6), np.uint8)
    entries = []
    image_ns = [base + i * 50_000_000 for i in range(40)]  # a 20 Hz camera, sampled at 10 Hz below
    odom_ns = [base + 230_000_000 + i * 20_000_000 for i in range(80)]  # 50 Hz odometry, starting late
    odom_ns.append(image_ns[20])  # and one exactly at an image stamp ("at or before")
    odom_ns.sort()
    gt_ns = [base + 10_000_000 + i * 200_000_000 for i in range(11)]  # 5 Hz PoseStamped ground truth
    for k, s in enumerate(image_ns):
        entries.append(("/cam", IMAGE_T, s + 40_000_000, kit.mono(s, img + k)))
    for k, s in enumerate(odom_ns):  # received 30 ms after stamping: association must use stamps
        entries.append(("/odom", ODOM_T, s + 30_000_000, kit.odom(s, 0.01 * k, 0.0, 0.0)))  # 1 cm per message
    for k, s in enumerate(gt_ns):
        entries.append(("/gt", "geometry_msgs/msg/PoseStamped", s, kit.pose_stamped(s, 0.0, float(k), 0.0)))
    entries.sort(key=lambda e: e[2])
    p = write_messages(_bag_path(tmp_path, "assoc", fmt), fmt, entries)

    tr = bags.read_traverse(p, "/cam", "/odom", gt_topic="/gt")
    sampled = np.array(image_ns[::2])
    want_rows = [s for s in sampled if s >= odom_ns[0] and s >= gt_ns[0]]
    np.testing.assert_array_equal(bags.seconds_to_ns(tr.times_s), want_rows)
    # both neighbours lie within the 0.5 s age limit: linear between them, by stamp (not by receive time)
    np.testing.assert_allclose(tr.odom_xyyaw[:, 0], np.interp(want_rows, odom_ns, 0.01 * np.arange(len(odom_ns))))
    np.testing.assert_allclose(tr.gt_xyyaw[:, 1], np.interp(want_rows, gt_ns, np.arange(len(gt_ns), dtype=float)))
    at_image = want_rows.index(image_ns[20])  # a message exactly at the image stamp is taken as it is
    assert tr.odom_xyyaw[at_image, 0] == 0.01 * odom_ns.index(image_ns[20])
    for s, im in zip(want_rows, tr.images[:, 0, 0], strict=True):
        assert im == image_ns.index(s)
    assert tr.metadata["n_sampled"] == len(sampled)
    assert tr.metadata["n_dropped"] == len(sampled) - len(want_rows)


def test_zero_header_stamp_falls_back_to_receive_time(tmp_path):
    kit = Kit(True)
    entries = []
    for i in range(10):
        recv = 50 * NS + i * 100_000_000
        entries.append(("/cam", IMAGE_T, recv, kit.mono(0, np.full((2, 3), i, np.uint8))))
        entries.append(("/odom", ODOM_T, recv, kit.odom(recv - 1, 0.1 * i, 0.0, 0.0)))
    p = write_messages(tmp_path / "z.bag", "ros1", entries)
    tr = bags.read_traverse(p, "/cam", "/odom")
    np.testing.assert_array_equal(bags.seconds_to_ns(tr.times_s), [50 * NS + i * 100_000_000 for i in range(10)])
    np.testing.assert_array_equal(tr.images[:, 0, 0], np.arange(10))


def test_sampling_on_odometry_when_there_are_no_images(tmp_path):
    kit = Kit(False)
    entries = [
        ("/odom", ODOM_T, 7 * NS + i * 20_000_000, kit.odom(7 * NS + i * 20_000_000, 0.01 * i, -0.01 * i, 0.1))
        for i in range(100)
    ]
    p = write_messages(tmp_path / "od", "ros2-sqlite", entries)
    tr = bags.read_traverse(p, None, "/odom", rate_hz=10.0)
    np.testing.assert_array_equal(tr.odom_xyyaw[:, 0], 0.01 * np.arange(0, 100, 5))
    np.testing.assert_allclose(tr.odom_xyyaw[:, 2], 0.1, atol=1e-15)
    assert tr.images is None and tr.metadata["sampled_on"] == "odom"


# ---- image decoding ----------------------------------------------------------------------------------------------


def test_raw_image_encodings_with_padding_and_endianness(tmp_path):
    kit = Kit(True)
    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    grey = bgr[:, :, 1]
    hi16 = grey.astype(np.uint16) * 256 + rng.integers(0, 256, grey.shape).astype(np.uint16)  # low byte is noise

    def padded(rows: np.ndarray, pad: int) -> tuple[np.ndarray, int]:
        rows = rows.reshape(rows.shape[0], -1)
        out = np.concatenate([rows, np.full((rows.shape[0], pad), 77, np.uint8)], axis=1)
        return out, out.shape[1]

    cases = {  # topic -> (encoding, payload rows (H, bytes), big-endian, expected)
        "mono8": ("mono8", grey, 0, grey),
        "bgr8": ("bgr8", bgr, 0, bgr),
        "rgb8": ("rgb8", bgr[:, :, ::-1], 0, bgr),
        "bgra8": ("bgra8", np.dstack([bgr, np.full(grey.shape, 9, np.uint8)]), 0, bgr),
        "rgba8": ("rgba8", np.dstack([bgr[:, :, ::-1], np.full(grey.shape, 9, np.uint8)]), 0, bgr),
        "mono16le": ("mono16", hi16.astype("<u2").view(np.uint8), 0, grey),
        "mono16be": ("mono16", hi16.astype(">u2").view(np.uint8), 1, grey),
    }
    entries = []
    for k in range(3):
        s = 10 * NS + k * 100_000_000
        for name, (enc, payload, big, _) in cases.items():
            data, step = padded(np.ascontiguousarray(payload), pad=k + 1)  # padding differs per frame
            entries.append((f"/{name}", IMAGE_T, s, kit.image(s, enc, 5, 7, step, data, big)))
        entries.append(("/odom", ODOM_T, s, kit.odom(s, 0.0, 0.0, 0.0)))
    p = write_messages(tmp_path / "enc.bag", "ros1", entries)
    for name, (_, _, _, want) in cases.items():
        tr = bags.read_traverse(p, f"/{name}", "/odom")
        assert tr.images.shape == (3, *want.shape), name
        for im in tr.images:
            np.testing.assert_array_equal(im, want, err_msg=name)


def test_compressed_jpeg_and_png_decode_like_opencv(tmp_path):
    kit = Kit(False)
    rng = np.random.default_rng(4)
    img = cv2.GaussianBlur(rng.integers(0, 256, (16, 20, 3), dtype=np.uint8), (5, 5), 0)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    png_bgra = cv2.imencode(".png", np.dstack([img, np.full(img.shape[:2], 200, np.uint8)]))[1].tobytes()
    png16 = cv2.imencode(".png", img[:, :, 0].astype(np.uint16) * 257)[1].tobytes()
    entries = []
    for k in range(2):
        s = 3 * NS + k * 100_000_000
        entries += [
            ("/jpg", bags.COMPRESSED_IMAGE, s, kit.compressed(s, jpg, "jpeg")),
            ("/bgra", bags.COMPRESSED_IMAGE, s, kit.compressed(s, png_bgra)),
            ("/p16", bags.COMPRESSED_IMAGE, s, kit.compressed(s, png16)),
            ("/odom", ODOM_T, s, kit.odom(s, 0.0, 0.0, 0.0)),
        ]
    p = write_messages(tmp_path / "c.mcap", "ros2-mcap", entries)  # a folder named c.mcap
    np.testing.assert_array_equal(
        bags.read_traverse(p, "/jpg", "/odom").images[1], cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    )
    np.testing.assert_array_equal(bags.read_traverse(p, "/bgra", "/odom").images[0], img)
    np.testing.assert_array_equal(bags.read_traverse(p, "/p16", "/odom").images[0], img[:, :, 0])


# ---- poses -------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite"])
def test_read_poses_reduces_covariance_to_x_y_yaw(tmp_path, fmt):
    kit = Kit(fmt == "ros1")
    cov = np.arange(36, dtype=np.float64)
    entries = []
    for i in range(5):
        s = 2 * NS + i * 100_000_000
        entries.append(("/odom", ODOM_T, s, kit.odom(s, 1.0 * i, 2.0, 0.3 * i, cov + i)))
        entries.append(
            ("/amcl_pose", "geometry_msgs/msg/PoseWithCovarianceStamped", s, kit.pose_cov(s, i, 0, -1.0, cov))
        )
        entries.append(("/pose", "geometry_msgs/msg/PoseStamped", s, kit.pose_stamped(s, i, 1, 3.0)))
    p = write_messages(_bag_path(tmp_path, "poses", fmt), fmt, entries)
    want = np.array([[0, 1, 5], [6, 7, 11], [30, 31, 35]], dtype=np.float64)
    od = bags.read_poses(p, "/odom")
    assert od.msgtype == ODOM_T and len(od) == 5
    np.testing.assert_array_equal(od.covariance, want[None] + np.arange(5)[:, None, None])
    np.testing.assert_allclose(od.xyyaw, np.c_[np.arange(5.0), np.full(5, 2.0), 0.3 * np.arange(5)], atol=1e-15)
    amcl = bags.read_poses(p, "/amcl_pose")
    np.testing.assert_array_equal(amcl.covariance, np.broadcast_to(want, (5, 3, 3)))
    np.testing.assert_allclose(amcl.xyyaw[:, 2], -1.0, atol=1e-15)
    ps = bags.read_poses(p, "/pose")
    assert ps.covariance is None
    np.testing.assert_allclose(ps.xyyaw[:, 2], 3.0, atol=1e-15)
    np.testing.assert_array_equal(ps.times_s, bags.ns_to_seconds(2 * NS + np.arange(5) * 100_000_000))


def test_navsatfix_becomes_local_metres_with_heading_of_travel(tmp_path):
    kit = Kit(True)
    lat0, lon0 = math.radians(-27.47), math.radians(153.03)
    a, e2 = 6378137.0, 6.69437999014e-3
    m_rad = a * (1 - e2) / (1 - e2 * math.sin(lat0) ** 2) ** 1.5  # metres per radian of latitude
    n_rad = a / math.sqrt(1 - e2 * math.sin(lat0) ** 2) * math.cos(lat0)  # ... of longitude
    # 20 m east, then a 2-fix stop, then 20 m north
    east = np.r_[np.arange(0, 21, 2.0), [20.0, 20.0], np.full(10, 20.0)]
    north = np.r_[np.zeros(11), [0.0, 0.0], np.arange(2, 21, 2.0)]
    entries = []
    for i, (e, n) in enumerate(zip(east, north, strict=True)):
        s = 1 * NS + i * NS  # 1 Hz: a 2 m/s walk
        lat, lon = math.degrees(lat0 + n / m_rad), math.degrees(lon0 + e / n_rad)
        entries.append(("/gps/fix", "sensor_msgs/msg/NavSatFix", s, kit.navsat(s, lat, lon, 40.0)))
        entries.append(("/odom", ODOM_T, s, kit.odom(s, e, n, 0.0)))
    s = 1 * NS + len(east) * NS
    entries.append(("/gps/fix", "sensor_msgs/msg/NavSatFix", s, kit.navsat(s, 0.0, 0.0, 0.0, status=-1)))  # NO_FIX
    p = write_messages(tmp_path / "gps.bag", "ros1", entries)
    fix = bags.read_poses(p, "/gps/fix")
    assert len(fix) == len(east) and fix.covariance is None
    np.testing.assert_allclose(fix.xyyaw[:, 0], east, atol=0.01)
    np.testing.assert_allclose(fix.xyyaw[:, 1], north, atol=0.01)
    heading = fix.xyyaw[:, 2]
    np.testing.assert_allclose(heading[:12], 0.0, atol=1e-3)  # east, the stop keeps it
    np.testing.assert_allclose(heading[12:], math.pi / 2, atol=1e-3)  # north, the last fix keeps it
    tr = bags.read_traverse(p, None, "/odom", gt_topic="/gps/fix")
    np.testing.assert_allclose(tr.gt_xyyaw[:, :2], tr.odom_xyyaw[:, :2], atol=0.01)


# ---- inspect -----------------------------------------------------------------------------------------------------


def test_inspect_table_and_topic_suggestions(tmp_path):
    kit = Kit(False)
    img = np.zeros((4, 6), np.uint8)
    png = cv2.imencode(".png", img)[1].tobytes()
    entries = []
    for i in range(21):
        s = 9 * NS + i * 50_000_000
        entries.append(("/imu/data", "sensor_msgs/msg/Imu", s, kit.imu(s)))
        if i % 2 == 0:
            entries.append(("/camera/depth/image_raw", IMAGE_T, s, kit.mono(s, img)))
            entries.append(("/camera/color/image_raw/compressed", bags.COMPRESSED_IMAGE, s, kit.compressed(s, png)))
            entries.append(("/camera/color/image_raw", IMAGE_T, s, kit.mono(s, img)))
            entries.append(("/odom/true", ODOM_T, s, kit.odom(s, 0.0, 0.0, 0.0)))
            entries.append(("/jackal_velocity_controller/odom", ODOM_T, s, kit.odom(s, 0.0, 0.0, 0.0)))
    p = write_messages(tmp_path / "many", "ros2-mcap", entries)
    info = bags.inspect(p)
    assert info.storage == "ros2-mcap" and info.message_count == 21 + 5 * 11
    assert info.duration_s == pytest.approx(1.0)
    assert info.topics["/imu/data"].rate_hz == pytest.approx(20.0)
    assert info.topics["/imu/data"].duration_s == pytest.approx(1.0)
    assert info.topics["/odom/true"].count == 11 and info.topics["/odom/true"].rate_hz == pytest.approx(10.0)
    assert all(t.expected == t.count for t in info.topics.values()) and info.partial is None
    assert info.suggest_topics() == {
        "image_topic": "/camera/color/image_raw",
        "odom_topic": "/jackal_velocity_controller/odom",
        "gt_topic": "/odom/true",
        "descriptor_topic": None,
    }
    text = str(info)
    for name, t in info.topics.items():
        assert name in text and t.msgtype in text
    tr = bags.read_traverse(p, **info.suggest_topics())
    assert len(tr) == 11


# ---- descriptors computed while reading --------------------------------------------------------------------------


def test_descriptors_computed_in_batches_match_describing_the_images(tmp_path, monkeypatch):
    from vprfuse.datasets.descriptors import get_descriptor

    tr = _traverse(n=30, colour=True)
    p = bags.write_bag(tr, tmp_path / "d.bag", image_format="compressed")
    monkeypatch.setattr(traverse_reader, "DESCRIPTOR_BATCH", 7)  # 30 frames -> batches of 7, 7, 7, 7, 2
    got = bags.read_traverse(p, "/camera/image_raw", "/odom", gt_topic="/ground_truth/odom", descriptor="sad")
    assert got.images is None  # keep_images defaults to False with a descriptor
    assert got.metadata["descriptor"] == "sad"
    assert got.metadata["descriptor_params"] == get_descriptor("sad").params  # provenance of what computed them
    want = get_descriptor("sad").compute(tr.images)
    assert got.descriptors.dtype == np.float32 and got.descriptors.shape == want.shape
    np.testing.assert_array_equal(got.descriptors, want)
    both = bags.read_traverse(p, "/camera/image_raw", "/odom", descriptor="hog", keep_images=True)
    np.testing.assert_array_equal(both.images, tr.images)
    np.testing.assert_array_equal(both.descriptors, get_descriptor("hog").compute(tr.images))


# ---- the real bags in ../shared/data/bags ------------------------------------------------------------------------


def test_real_jackal_wheel_odometry(shared_data):
    p = shared_data / "bags" / "jackal_odom_imu.bag"
    topic = "/jackal_velocity_controller/odom"
    info = bags.inspect(p)
    assert info.storage == "ros1"
    assert info.topics[topic].msgtype == ODOM_T and info.topics[topic].count == 3060
    assert 61.0 < info.duration_s < 61.3
    assert info.topics[topic].rate_hz == pytest.approx(50.0, rel=0.01)
    assert info.suggest_topics()["odom_topic"] == topic and info.suggest_topics()["image_topic"] is None
    poses = bags.read_poses(p, topic)
    assert len(poses) == 3060 and poses.covariance.shape == (3060, 3, 3)
    assert 61.0 < poses.times_s[-1] - poses.times_s[0] < 61.3
    np.testing.assert_array_equal(poses.covariance, poses.covariance.transpose(0, 2, 1))
    assert np.isfinite(poses.xyyaw).all() and np.ptp(poses.xyyaw[:, :2], axis=0).max() > 0.1  # it moved
    tr = bags.read_traverse(p, None, topic)  # 10 Hz rows from 50 Hz odometry
    assert 600 <= len(tr) <= 615
    gaps = np.diff(tr.times_s)
    assert gaps.min() > 0.099 and np.median(gaps) == pytest.approx(0.1, abs=1e-6)
    idx = np.searchsorted(poses.stamps_ns, bags.seconds_to_ns(tr.times_s))
    np.testing.assert_array_equal(tr.odom_xyyaw, poses.xyyaw[idx])


def test_real_turtlebot_mcap_with_amcl_ground_truth(shared_data):
    p = shared_data / "bags" / "turtlebot_nav2.mcap"
    info = bags.inspect(p)
    assert info.storage == "ros2-mcap"
    assert info.suggest_topics()["odom_topic"] == "/odom" and info.suggest_topics()["gt_topic"] == "/amcl_pose"
    # AMCL publishes only while the robot moves: a 9.3 s silence is a gap of the ground truth, refused by default
    with pytest.raises(BagError, match=r"'/amcl_pose' has no message within 0.5 s .* a gap of 9.300 s"):
        bags.read_traverse(p, None, "/odom", gt_topic="/amcl_pose")
    tr = bags.read_traverse(p, None, "/odom", gt_topic="/amcl_pose", allow_gaps=True)
    amcl = bags.read_poses(p, "/amcl_pose")
    odom = bags.read_poses(p, "/odom")
    assert len(amcl) == 135 and amcl.covariance.shape == (135, 3, 3) and len(odom) == 2639
    assert len(tr) > 500 and tr.metadata["topics"]["gt"]["type"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    gaps = tr.metadata["gaps"]
    assert set(gaps) == {"gt"} and gaps["gt"]["frames"] == tr.metadata["n_gap_frames"] > 0
    rows = bags.seconds_to_ns(tr.times_s)
    assert rows[0] >= amcl.stamps_ns[0]
    # every kept row has an AMCL message within 0.5 s; its ground truth lies between the neighbours' (or is one)
    nearest = np.abs(rows[:, None] - amcl.stamps_ns[None, :]).min(axis=1)
    assert nearest.max() <= NS // 2
    b = np.searchsorted(amcl.stamps_ns, rows, side="right") - 1
    a = np.minimum(b + 1, len(amcl) - 1)
    lo = np.minimum(amcl.xyyaw[b, 0], amcl.xyyaw[a, 0]) - 1e-12
    hi = np.maximum(amcl.xyyaw[b, 0], amcl.xyyaw[a, 0]) + 1e-12
    assert ((tr.gt_xyyaw[:, 0] >= lo) & (tr.gt_xyyaw[:, 0] <= hi)).all()
    np.testing.assert_array_equal(tr.odom_xyyaw, odom.xyyaw[np.searchsorted(odom.stamps_ns, rows)])
    # distance from the start by odometry and by AMCL (frames differ by a rotation) agree over a 15 m run
    from_start = [np.linalg.norm(a[:, :2] - a[0, :2], axis=1) for a in (tr.odom_xyyaw, tr.gt_xyyaw)]
    assert from_start[0].max() > 10.0 and np.abs(from_start[0] - from_start[1]).max() < 1.5


def _tf_fields(path: Path, topic: str) -> list[tuple]:
    out = []
    for m in bags.iter_messages(path, [topic]):
        for tf in m.msg.transforms:
            tr, q = tf.transform.translation, tf.transform.rotation
            out.append(
                (
                    m.recv_ns,
                    tf.header.stamp.sec,
                    tf.header.stamp.nanosec,
                    tf.header.frame_id,
                    tf.child_frame_id,
                    tr.x,
                    tr.y,
                    tr.z,
                    q.x,
                    q.y,
                    q.z,
                    q.w,
                )
            )
    return out


def test_real_tf_example_same_messages_in_ros1_and_ros2(shared_data):
    ros1 = shared_data / "bags" / "tf_example.bag"
    ros2 = shared_data / "bags" / "tf_example"
    assert bags.inspect(ros1).storage == "ros1" and bags.inspect(ros2).storage == "ros2-sqlite"
    for topic in ("/tf", "/tf_static"):
        a, b = _tf_fields(ros1, topic), _tf_fields(ros2, topic)
        assert len(a) > 0 and a == b
    assert sum(1 for _ in bags.iter_messages(ros1, ["/tf"])) == 517


# ---- bad input ---------------------------------------------------------------------------------------------------


def _one_line_error(match: str, fn, *args, **kwargs) -> str:
    with pytest.raises(VprfuseError, match=match) as err:
        fn(*args, **kwargs)
    text = str(err.value)
    assert "\n" not in text
    return text


@pytest.fixture
def small_bag(tmp_path) -> Path:
    return bags.write_bag(_traverse(n=12), tmp_path / "s.bag")


def test_missing_path_and_unrecognised_files(tmp_path):
    _one_line_error("not found", bags.read_traverse, tmp_path / "none.bag", "/cam", "/odom")
    _one_line_error("not found", bags.inspect, tmp_path / "none")
    (tmp_path / "notes.txt").write_text("hello")
    _one_line_error("unrecognised bag", bags.inspect, tmp_path / "notes.txt")
    (tmp_path / "empty_dir").mkdir()
    _one_line_error("metadata.yaml", bags.read_poses, tmp_path / "empty_dir", "/odom")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 100)
    _one_line_error("junk.bag: cannot open bag", bags.inspect, tmp_path / "junk.bag")


def test_missing_topic_lists_the_bags_topics_with_types(small_bag):
    text = _one_line_error(
        "odom topic '/nope' not in the bag", bags.read_traverse, small_bag, "/camera/image_raw", "/nope"
    )
    assert str(small_bag) in text
    for t in ("/camera/image_raw (sensor_msgs/msg/Image)", "/odom (nav_msgs/msg/Odometry)", "/ground_truth/odom"):
        assert t in text
    _one_line_error("requested topic '/x' not in the bag", lambda: list(bags.iter_messages(small_bag, ["/x"])))


def test_topic_of_the_wrong_type(small_bag):
    _one_line_error(
        r"image topic '/odom' has type nav_msgs/msg/Odometry; expected sensor_msgs/msg/Image or",
        bags.read_traverse,
        small_bag,
        "/odom",
        "/odom",
    )
    _one_line_error("odom topic '/camera/image_raw' has type", bags.read_traverse, small_bag, None, "/camera/image_raw")
    _one_line_error("descriptor topic", bags.read_traverse, small_bag, None, "/odom", descriptor_topic="/odom")
    _one_line_error("pose topic", bags.read_poses, small_bag, "/camera/image_raw")


@pytest.mark.parametrize("fmt", bags.FORMATS)
def test_truncated_bags(tmp_path, fmt):
    p = bags.write_bag(_traverse(n=20), _bag_path(tmp_path, "t", fmt), format=fmt)
    f = p if fmt == "ros1" else next(x for x in p.iterdir() if x.suffix in (".db3", ".mcap"))
    data = f.read_bytes()
    for frac in (0.5, 0.97):
        f.write_bytes(data[: int(len(data) * frac)])
        _one_line_error(
            f"{p.name}.*(truncated or corrupt|cannot open bag)", bags.read_traverse, p, "/camera/image_raw", "/odom"
        )
        _one_line_error("truncated or corrupt", bags.inspect, p)


@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite"])
def test_corrupt_bags(tmp_path, fmt):
    p = bags.write_bag(_traverse(n=20), _bag_path(tmp_path, "c", fmt), format=fmt)
    f = p if fmt == "ros1" else next(x for x in p.iterdir() if x.suffix == ".db3")
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 3000] = np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    f.write_bytes(bytes(data))
    _one_line_error("truncated or corrupt", bags.read_traverse, p, "/camera/image_raw", "/odom")


def test_undecodable_images(tmp_path):
    kit = Kit(True)
    entries = []
    for i in range(3):
        s = 4 * NS + i * 100_000_000
        entries.append(("/jpg", bags.COMPRESSED_IMAGE, s, kit.compressed(s, b"not a jpeg at all", "jpeg")))
        entries.append(("/short", IMAGE_T, s, kit.image(s, "mono8", 4, 6, 6, np.zeros(20, np.uint8))))
        entries.append(("/yuv", IMAGE_T, s, kit.image(s, "yuv422", 4, 6, 12, np.zeros(48, np.uint8))))
        entries.append(("/odom", ODOM_T, s, kit.odom(s, 0.0, 0.0, 0.0)))
    p = write_messages(tmp_path / "u.bag", "ros1", entries)
    _one_line_error(r"topic '/jpg' message 0 field 'data': undecodable", bags.read_traverse, p, "/jpg", "/odom")
    _one_line_error(
        r"topic '/short' message 0: undecodable image.*got 20 bytes", bags.read_traverse, p, "/short", "/odom"
    )
    _one_line_error(r"field 'encoding' is 'yuv422'; expected one of mono8", bags.read_traverse, p, "/yuv", "/odom")


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_unsorted_and_duplicate_stamps(tmp_path, fmt):
    kit = Kit(fmt == "ros1")
    img = np.zeros((2, 2), np.uint8)
    cam_ns = [6 * NS + i * 100_000_000 for i in range(6)]
    cam_ns[3], cam_ns[4] = cam_ns[4], cam_ns[3]  # two frames swapped
    odom_ns = [6 * NS + i * 100_000_000 for i in range(6)]
    odom_ns[2] = odom_ns[1]  # a duplicate
    entries = []
    for i in range(6):
        recv = 6 * NS + i * 100_000_000 + 1
        entries.append(("/cam", IMAGE_T, recv, kit.mono(cam_ns[i], img)))
        entries.append(("/cam_ok", IMAGE_T, recv, kit.mono(recv, img)))
        entries.append(("/odom", ODOM_T, recv, kit.odom(odom_ns[i], 0.0, 0.0, 0.0)))
    p = write_messages(_bag_path(tmp_path, "u", fmt), fmt, entries)
    _one_line_error(
        r"topic '/cam' field 'header.stamp' must be strictly increasing; message 4",
        bags.read_traverse,
        p,
        "/cam",
        "/odom",
    )
    _one_line_error(
        r"topic '/odom' .*strictly increasing; message 2 .*duplicate", bags.read_traverse, p, "/cam_ok", "/odom"
    )
    _one_line_error(r"'/odom' .*strictly increasing", bags.read_poses, p, "/odom")


def test_bad_arguments(tmp_path, small_bag):
    tr = _traverse(n=5)
    _one_line_error("argument 'format'", bags.write_bag, tr, tmp_path / "a.bag", format="ros3")
    _one_line_error("argument 'image_format'", bags.write_bag, tr, tmp_path / "a.bag", image_format="jpeg")
    _one_line_error("needs a '.bag' file name", bags.write_bag, tr, tmp_path / "a.db3x")
    _one_line_error("ROS2 bag is a folder", bags.write_bag, tr, tmp_path / "b.bag", format="ros2-mcap")
    with pytest.raises(TypeError, match="argument 'traverse'"):  # a programming error, not a user's
        bags.write_bag({"times_s": []}, tmp_path / "c.bag")
    _one_line_error("distinct topics", bags.write_bag, tr, tmp_path / "d.bag", topics=bags.BagTopics(gt="/odom"))
    _one_line_error("argument 'rate_hz'", bags.read_traverse, small_bag, "/camera/image_raw", "/odom", rate_hz=-1)
    _one_line_error("argument 'rate_hz'", bags.read_traverse, small_bag, "/camera/image_raw", "/odom", rate_hz="fast")
    _one_line_error(
        "'descriptor' and 'descriptor_topic'",
        bags.read_traverse,
        small_bag,
        "/camera/image_raw",
        "/odom",
        descriptor="sad",
        descriptor_topic="/d",
    )
    _one_line_error(
        "argument 'descriptor': needs images", bags.read_traverse, small_bag, None, "/odom", descriptor="sad"
    )
    _one_line_error("argument 'keep_images'", bags.read_traverse, small_bag, None, "/odom", keep_images=True)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.bag"]


def test_no_overlap_between_images_and_odometry(tmp_path):
    kit = Kit(True)
    entries = [("/cam", IMAGE_T, NS + i, kit.mono(NS + i * 100_000_000, np.zeros((2, 2), np.uint8))) for i in range(3)]
    entries.append(("/odom", ODOM_T, NS + 5, kit.odom(9 * NS, 0.0, 0.0, 0.0)))
    p = write_messages(tmp_path / "gap.bag", "ros1", entries)
    _one_line_error(
        "none of the 3 sampled rows of '/cam' has a odom message at or before it",
        bags.read_traverse,
        p,
        "/cam",
        "/odom",
    )


def test_a_fast_topic_is_held_to_the_speed_limit_and_the_message_adds_up() -> None:
    from vprfuse.datasets.bags.motion import check_motion
    from vprfuse.datasets.bags.poses import PoseSeries

    n = 500
    stamps = np.arange(n, dtype=np.int64) * 20_000_000  # 50 Hz: steps shorter than the 50 ms span
    x = 3.0 * stamps / 1e9  # 3 m/s
    series = PoseSeries(stamps / 1e9, np.column_stack([x, np.zeros(n), np.zeros(n)]), None, "Odometry", stamps, "/o")
    check_motion("a.bag", series, 3.5, math.inf)
    with pytest.raises(DataError) as err:
        check_motion("a.bag", series, 2.5, math.inf)  # 0.06 m per 20 ms step: 1.2 m/s if one step counted as 50 ms
    msg = str(err.value)
    assert "moves 0.180 m in 0.060 s (3 m/s" in msg and "since message 0" in msg
