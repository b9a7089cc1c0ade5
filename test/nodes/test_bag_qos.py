"""Bags keep their QoS both ways, as rosbag2 does: replay publishes each topic as its recorded
publishers offered it (a latched ``/tf_static`` reaches a subscriber that joins later), and the
recorder stores what the publishers offer. The bags come from rosbags' Writer and from rosbags'
rosbag1 -> rosbag2 converter, neither written here."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import collecting, ros_process, scaled, tool_command
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import PointCloud2
from tf2_msgs.msg import TFMessage

from dadt_ros.data.bags import bag_topic_qos, read_bag
from dadt_ros.nodes.bag_qos import offer_of, replay_profile

START_NS = 1_650_000_000_000_000_000
PERIOD_NS = 100_000_000
FRAMES = 60
LONG = 400  # a 40 s replay, stopped once checked: it outlasts a late subscriber's match
NEVER = QosTime(2147483647, 4294967295)  # rosbag2's "infinite" in metadata
LATCHED = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    NEVER,
    NEVER,
    QosLiveliness.AUTOMATIC,
    NEVER,
    avoid_ros_namespace_conventions=False,
)
SENSOR = LATCHED._replace(
    depth=5, reliability=QosReliability.BEST_EFFORT, durability=QosDurability.VOLATILE
)
BEST_EFFORT = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATE_LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


def cloud(store, index: int, ros1: bool):
    """A 50-point xyzi cloud (values from its index) in ``store``'s PointCloud2."""
    types = store.types
    points = np.full((50, 4), index, dtype=np.float32) + np.arange(4, dtype=np.float32)
    stamp = types["builtin_interfaces/msg/Time"](
        sec=(START_NS + index * PERIOD_NS) // 10**9, nanosec=(index * PERIOD_NS) % 10**9
    )
    header = {"stamp": stamp, "frame_id": "velodyne", **({"seq": index} if ros1 else {})}
    fields = [
        types["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
        for i, n in enumerate(("x", "y", "z", "intensity"))
    ]
    return types["sensor_msgs/msg/PointCloud2"](
        header=types["std_msgs/msg/Header"](**header),
        height=1,
        width=len(points),
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * len(points),
        data=points.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def tf_static(store, ros1: bool):
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=START_NS // 10**9, nanosec=0)
    header = {"stamp": stamp, "frame_id": "base_link", **({"seq": 0} if ros1 else {})}
    transform = types["geometry_msgs/msg/TransformStamped"](
        header=types["std_msgs/msg/Header"](**header),
        child_frame_id="lidar",
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=1.8),
            rotation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    return types["tf2_msgs/msg/TFMessage"](transforms=[transform])


def rosbags_bag(tmp_path: Path, frames: int = FRAMES) -> Path:
    """rosbag2 (MCAP) written by rosbags: latched /tf_static once, then best-effort clouds."""
    store = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / "latched"
    with Writer2(path, version=9) as writer:
        tf = writer.add_connection(
            "/tf_static", "tf2_msgs/msg/TFMessage", typestore=store, offered_qos_profiles=[LATCHED]
        )
        points = writer.add_connection(
            "/points", "sensor_msgs/msg/PointCloud2", typestore=store, offered_qos_profiles=[SENSOR]
        )
        writer.write(
            tf, START_NS, store.serialize_cdr(tf_static(store, False), "tf2_msgs/msg/TFMessage")
        )
        for i in range(frames):
            msg = store.serialize_cdr(cloud(store, i, False), "sensor_msgs/msg/PointCloud2")
            writer.write(points, START_NS + i * PERIOD_NS, msg)
    return path


def converted_rosbag1_bag(tmp_path: Path, frames: int = FRAMES) -> Path:
    """A ROS 1 bag (latched /tf_static, clouds) turned into rosbag2 MCAP by rosbags' converter."""
    from rosbags.convert.converter import convert

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(
        get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    )
    source = tmp_path / "ros1.bag"
    with Writer1(source) as writer:
        tf = writer.add_connection(
            "/tf_static", "tf2_msgs/msg/TFMessage", typestore=store, latching=1
        )
        points = writer.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        writer.write(
            tf, START_NS, store.serialize_ros1(tf_static(store, True), "tf2_msgs/msg/TFMessage")
        )
        for i in range(frames):
            msg = store.serialize_ros1(cloud(store, i, True), "sensor_msgs/msg/PointCloud2")
            writer.write(points, START_NS + i * PERIOD_NS, msg)
    target = tmp_path / "converted"
    convert([source], target, "mcap", 9, None, "file", None, None, [], [], [], [])
    return target


BAG_MAKERS = {"rosbags_writer": rosbags_bag, "rosbags_convert_rosbag1": converted_rosbag1_bag}


@pytest.mark.parametrize("maker", sorted(BAG_MAKERS))
def test_bags_from_other_tools_read_with_their_qos(tmp_path, maker):
    bag = BAG_MAKERS[maker](tmp_path)
    offers = bag_topic_qos(bag)
    assert [o.durability for o in offers["/tf_static"]] == [QosDurability.TRANSIENT_LOCAL]
    latched = replay_profile(offers["/tf_static"], queue=10)
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.reliability == ReliabilityPolicy.RELIABLE
    frames = list(read_bag(bag))
    assert len(frames) == FRAMES
    assert np.array_equal(frames[7].points[:, 0], np.full(50, 7.0, dtype=np.float32))
    assert frames[7].stamp_ns == START_NS + 7 * PERIOD_NS


def late_latched_subscriber(bag: Path, qos: str, expect: bool = True) -> tuple[list, int]:
    """Replay ``bag``; once five clouds arrived, subscribe to /tf_static transient-local.
    Returns what that subscriber got and when it subscribed (ns): within 3 s (scaled) when a
    message is expected, else in 3 s (a delivery takes well under one, see the other test)."""
    # Best effort matches the clouds whether the bag offers them reliably or not.
    with (
        collecting({"/points": PointCloud2}, qos=BEST_EFFORT) as collector,
        ros_process(
            tool_command("replay", str(bag), "--qos", qos, "--wait-topic", "/points=1"),
            ready="replaying",
        ),
    ):
        assert len(collector.wait_for("/points", 5, timeout=20)) >= 5
        joined_ns = time.time_ns()
        collector.node.create_subscription(
            TFMessage,
            "/tf_static",
            lambda msg, info: collector.add("/tf_static", msg, info),
            LATE_LATCHED,
        )
        if expect:
            collector.wait_for("/tf_static", 1, timeout=3)
        else:
            time.sleep(3.0)
        return collector.messages("/tf_static"), joined_ns


@pytest.mark.parametrize("maker", sorted(BAG_MAKERS))
def test_replay_keeps_latching_for_a_late_subscriber(ros_domain, tmp_path, maker):
    received, joined_ns = late_latched_subscriber(BAG_MAKERS[maker](tmp_path, LONG), "bag")
    assert len(received) == 1
    assert received[0].msg.transforms[0].child_frame_id == "lidar"
    assert received[0].msg.transforms[0].transform.translation.z == pytest.approx(1.8)
    assert received[0].source_ns < joined_ns  # sent before the subscriber existed


def test_a_volatile_replay_loses_the_latched_message(ros_domain, tmp_path):
    """What the bag's QoS prevents: one profile for every topic, as replay used to do."""
    received, _ = late_latched_subscriber(rosbags_bag(tmp_path, LONG), "reliable", expect=False)
    assert received == []


def test_remap_start_offset_and_topics(ros_domain, tmp_path):
    bag = rosbags_bag(tmp_path)
    # Reliable both ends: at --rate 0 a best-effort cloud may be dropped on a loaded machine,
    # and this test is about which frames go out on which topic, not about delivery.
    with collecting({"/robot1/points": PointCloud2}, qos=RELIABLE) as collector:
        with ros_process(
            tool_command(
                "replay",
                str(bag),
                "--rate",
                "0",
                "--qos",
                "reliable",
                "--queue",
                "100",
                "--topics",
                "/points",
                "--remap",
                "/points:=/robot1/points",
                "--start-offset",
                "5.05",
                "--wait-topic",
                "/robot1/points=1",
            ),
            ready="replaying",
        ) as replay:
            assert replay.wait(scaled(30)) == 0
        clouds = collector.wait_for("/robot1/points", 9, timeout=5)
    stamps = [c.msg.header.stamp.nanosec for c in clouds]
    # Frames 51..59: the first 5.05 s are skipped; only /points went out, renamed.
    assert stamps == [(i * PERIOD_NS) % 10**9 for i in range(51, FRAMES)]
    assert "/robot1/points" in replay.output() and "/tf_static" not in replay.output()


def test_replay_option_errors(ros_domain, tmp_path, capsys):
    from dadt_ros.cli import main

    bag = rosbags_bag(tmp_path)
    assert main(["replay", str(bag), "--remap", "/nope:=/x"]) == 1
    assert "cannot remap /nope: not replayed" in capsys.readouterr().err
    assert main(["replay", str(bag), "--remap", "/points:=/tf_static"]) == 1
    assert "several topics would be published on /tf_static" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["replay", str(bag), "--remap", "/points"])
    assert "expected FROM:=TO" in capsys.readouterr().err


def test_recorder_stores_what_publishers_offer(ros_domain, tmp_path):
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Header

    out = tmp_path / "recorded.mcap"
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("offers", context=context)
    try:
        latched = node.create_publisher(TFMessage, "/tf_static", LATE_LATCHED)
        sensor = node.create_publisher(
            Header, "/tick", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
        )
        latched.publish(TFMessage())  # before the recorder exists: latching brings it
        with ros_process(
            tool_command("record", "--out", str(out), "--topics", "/tf_static", "/tick"),
            ready="recording",
        ) as recorder:
            deadline = time.monotonic() + scaled(20)
            while sensor.get_subscription_count() == 0 or latched.get_subscription_count() == 0:
                assert time.monotonic() < deadline, "the recorder never subscribed"
                time.sleep(0.05)
            for _ in range(3):
                sensor.publish(Header(frame_id="tick"))
                time.sleep(0.1)
            time.sleep(scaled(0.5))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert "recorded" in recorder.output()
    offers = bag_topic_qos(out)
    (tf_offer,) = offers["/tf_static"]
    assert tf_offer.durability == QosDurability.TRANSIENT_LOCAL
    assert tf_offer.reliability == QosReliability.RELIABLE
    # Discovery does not carry history or depth: the graph reports UNKNOWN/0, stored as such.
    assert (tf_offer.history, tf_offer.depth) == (QosHistory.UNKNOWN, 0)
    (tick_offer,) = offers["/tick"]
    assert tick_offer.reliability == QosReliability.BEST_EFFORT
    assert tick_offer.durability == QosDurability.VOLATILE
    from dadt_ros.data.bags import bag_info

    topics = bag_info(out)["topics"]
    assert topics["/tf_static"]["count"] == 1 and topics["/tick"]["count"] >= 1


def test_offers_round_trip_through_rclpy_profiles():
    profile = QoSProfile(
        depth=3, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE
    )
    offer = offer_of(profile)
    assert (offer.depth, offer.reliability, offer.durability) == (
        3,
        QosReliability.BEST_EFFORT,
        QosDurability.VOLATILE,
    )
    mixed = replay_profile([LATCHED, SENSOR], queue=10)  # one latched, one sensor publisher
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    assert mixed.durability == DurabilityPolicy.VOLATILE
    assert replay_profile([LATCHED._replace(depth=20)], queue=10).depth == 20
    assert replay_profile([], queue=10) is None
