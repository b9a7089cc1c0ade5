"""``dadt replay``: a bag's bytes reach a subscriber in another process, timed, looped, with
/clock, under both QoS choices (120k-point clouds through shared memory), and stop cleanly."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from ros_harness import collecting, ros_process, same_payload, tool_command  # noqa: E402
from rosbags.rosbag2 import Writer  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from vision_msgs.msg import Detection3DArray  # noqa: E402

from dadt_ros.cli import main  # noqa: E402
from dadt_ros.data.bags import read_raw_messages, write_bag  # noqa: E402
from dadt_ros.data.frame import LabelledFrame  # noqa: E402
from dadt_ros.nodes.ros_cloud import stamp_to_ns  # noqa: E402

TOPICS = {"/points": PointCloud2, "/labels": Detection3DArray}
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 100_000_000


def make_frames(count: int, num_points: int, seed: int = 0) -> list[LabelledFrame]:
    rng = np.random.default_rng(seed)
    return [
        LabelledFrame(
            frame_id=f"{i:06d}",
            points=rng.normal(0, 15, (num_points, 4)).astype(np.float32),
            boxes=np.array([[5.0 + i, 2.0, -0.8, 4.0, 1.8, 1.5, 0.1 * i]]),
            names=["Car"],
            stamp_ns=START_NS + i * PERIOD_NS,
        )
        for i in range(count)
    ]


@pytest.fixture
def small_bag(tmp_path: Path) -> Path:
    return write_bag(tmp_path / "small.mcap", make_frames(6, 500)).path


def raw_of(bag: Path, topic: str) -> list[bytes]:
    return [m.data for m in read_raw_messages(bag, [topic])]


def all_same_payloads(received: list, sent: list[bytes]) -> bool:
    return len(received) == len(sent) and all(
        same_payload(r.msg, s) for r, s in zip(received, sent, strict=True)
    )


def test_reliable_replay_is_bit_identical_with_stamps(ros_domain, small_bag):
    with collecting(TOPICS, raw=True) as collector:
        with ros_process(
            tool_command("replay", str(small_bag), "--rate", "4", "--wait-subscribers", "1"),
            ready="replaying",
        ) as replay:
            assert replay.wait(30) == 0
        clouds = collector.wait_for("/points", 6, timeout=5)
        labels = collector.wait_for("/labels", 6, timeout=5)
    assert all_same_payloads(clouds, raw_of(small_bag, "/points"))
    assert all_same_payloads(labels, raw_of(small_bag, "/labels"))
    stamps = [stamp_to_ns(deserialize_message(c.msg, PointCloud2).header.stamp) for c in clouds]
    assert stamps == [START_NS + i * PERIOD_NS for i in range(6)]
    frame_ids = {deserialize_message(c.msg, PointCloud2).header.frame_id for c in clouds}
    assert frame_ids == {"velodyne"}
    assert "/points" in replay.output() and "12 messages" in replay.output()


def test_sensor_data_large_clouds_arrive_through_shared_memory(ros_domain, tmp_path):
    """120k points (1.9 MB) per cloud at 10 Hz with best effort: UDP fragments of such
    messages get lost (9 to 15 of 20 arrived without the profile), the SHM transport of
    config/fastdds_shm.xml carries them. The subscriber keeps every cloud it is handed (depth
    20), so a busy test machine delaying its thread loses none."""
    bag = write_bag(tmp_path / "large.mcap", make_frames(20, 120_000)).path
    keep_all = QoSProfile(depth=20, reliability=ReliabilityPolicy.BEST_EFFORT)
    with collecting({"/points": PointCloud2}, raw=True, qos=keep_all) as collector:
        with ros_process(
            tool_command(
                "replay",
                str(bag),
                "--qos",
                "sensor_data",
                "--topics",
                "/points",
                "--wait-subscribers",
                "1",
            ),
            ready="replaying",
        ) as replay:
            assert replay.wait(30) == 0
        clouds = collector.wait_for("/points", 20, timeout=3)
    assert len(clouds) >= 16, f"only {len(clouds)} of 20 clouds arrived"
    expected = {
        stamp_to_ns(deserialize_message(raw, PointCloud2).header.stamp): raw
        for raw in raw_of(bag, "/points")
    }
    for cloud in clouds:
        stamp = stamp_to_ns(deserialize_message(cloud.msg, PointCloud2).header.stamp)
        assert same_payload(cloud.msg, expected[stamp])


def test_clock_follows_bag_time_and_max_frames_counts_across_loops(ros_domain, small_bag):
    topics = {**TOPICS, "/clock": Clock}
    with collecting(topics, raw=False) as collector:
        with ros_process(
            tool_command(
                "replay",
                str(small_bag),
                "--rate",
                "2",
                "--clock",
                "--loop",
                "--max-frames",
                "8",
                "--wait-subscribers",
                "1",
            ),
            ready="replaying",
        ) as replay:
            assert replay.wait(30) == 0
        collector.wait_for("/labels", 8, timeout=5)
        clocks = [stamp_to_ns(m.msg.clock) for m in collector.messages("/clock")]
        clouds = [stamp_to_ns(m.msg.header.stamp) for m in collector.messages("/points")]
        labels = [stamp_to_ns(m.msg.header.stamp) for m in collector.messages("/labels")]
    pass_stamps = [START_NS + i * PERIOD_NS for i in range(6)]
    assert clouds == pass_stamps + pass_stamps[:2]  # 8 clouds: a whole pass, then two more
    assert labels == clouds  # the labels of the last cloud go out too
    end = pass_stamps[-1]
    assert clocks and all(START_NS <= c <= end for c in clocks)
    assert len(clocks) > 8  # ticks while waiting, not only one per message
    first_pass = clocks[: clocks.index(end) + 1]
    assert first_pass == sorted(first_pass)  # bag time never runs backwards within a pass
    assert "16 messages (8 clouds)" in replay.output() and "2 pass(es)" in replay.output()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_a_looping_replay_with_exit_code_0(ros_domain, small_bag, sig):
    with collecting({"/points": PointCloud2}, raw=True) as collector:
        with ros_process(
            tool_command(
                "replay", str(small_bag), "--loop", "--topics", "/points", "--wait-subscribers", "1"
            ),
            ready="replaying",
            stop_signal=sig,
        ) as replay:
            assert len(collector.wait_for("/points", 2, timeout=10)) >= 2
    assert "interrupted" in replay.output()


def test_types_without_a_class_are_skipped(ros_domain, tmp_path, capsys):
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("int32 value", "nowhere_msgs/msg/Thing"))
    bag = tmp_path / "mixed"
    with Writer(bag, version=9) as writer:
        thing = writer.add_connection("/thing", "nowhere_msgs/msg/Thing", typestore=store)
        header = writer.add_connection("/header", "std_msgs/msg/Header", typestore=store)
        for i in range(3):
            value = store.types["nowhere_msgs/msg/Thing"](value=i)
            writer.write(thing, i, store.serialize_cdr(value, "nowhere_msgs/msg/Thing"))
            stamp = store.types["builtin_interfaces/msg/Time"](sec=i, nanosec=0)
            msg = store.types["std_msgs/msg/Header"](stamp=stamp, frame_id="x")
            writer.write(header, i, store.serialize_cdr(msg, "std_msgs/msg/Header"))
    assert main(["replay", str(bag), "--rate", "0"]) == 0
    out = capsys.readouterr().out
    assert "replayed 3 messages" in out and "skipped (nowhere_msgs/msg/Thing)" in out


def test_bad_options_give_one_clear_error(ros_domain, small_bag, capsys):
    assert main(["replay", str(small_bag), "--topics", "/nope"]) == 1
    assert "no topic /nope" in capsys.readouterr().err
    assert main(["replay", str(small_bag.with_name("missing.mcap"))]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert main(["replay", str(small_bag), "--wait-subscribers", "1", "--wait-timeout", "0.2"]) == 1
    assert "subscriber(s) on /labels, /points) after 0.2 s" in capsys.readouterr().err
    waits = ["--wait-topic", "/points=2", "--wait-timeout", "0.2"]
    assert main(["replay", str(small_bag), *waits]) == 1
    assert "(2 subscriber(s) on /points) after 0.2 s" in capsys.readouterr().err
    assert main(["replay", str(small_bag), "--topics", "/labels", *waits]) == 1
    assert "cannot wait for /points: not replayed" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["replay", str(small_bag), "--wait-topic", "/points"])
    assert "expected TOPIC=N" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["replay", str(small_bag), "--rate", "-1"])
    assert "expected a number >= 0" in capsys.readouterr().err


def test_with_clock_the_bags_own_clock_is_not_replayed(ros_domain, tmp_path, capsys):
    """As rosbag2 does: --clock makes the replay the time source, so a /clock the bag recorded
    stays in the bag (two time sources would make every use_sim_time node jump)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / "with_clock"
    with Writer(bag, version=9) as writer:
        clock = writer.add_connection("/clock", "rosgraph_msgs/msg/Clock", typestore=store)
        header = writer.add_connection("/header", "std_msgs/msg/Header", typestore=store)
        for i in range(3):
            stamp = store.types["builtin_interfaces/msg/Time"](sec=1000 + i, nanosec=0)
            message = store.types["rosgraph_msgs/msg/Clock"](clock=stamp)
            writer.write(clock, i, store.serialize_cdr(message, "rosgraph_msgs/msg/Clock"))
            msg = store.types["std_msgs/msg/Header"](stamp=stamp, frame_id="x")
            writer.write(header, i, store.serialize_cdr(msg, "std_msgs/msg/Header"))
    assert main(["replay", str(bag), "--rate", "0", "--clock"]) == 0
    out = capsys.readouterr().out
    assert "replayed 3 messages" in out and "/clock" in out and "--clock publishes" in out
    assert main(["replay", str(bag), "--rate", "0"]) == 0  # without --clock: replayed as data
    assert "replayed 6 messages" in capsys.readouterr().out

    from dadt_ros.nodes.lifecycle import ros_node
    from dadt_ros.nodes.replay import CLOCK_TOPIC, BagReplayer

    with ros_node("clock_check") as node:
        replayer = BagReplayer(node, bag, rate=0, clock=True)
        assert CLOCK_TOPIC not in replayer.publishers and replayer.published_topics == ["/header"]
        # The bag reader is asked for the replayed topics only: no recorded /clock comes back.
        read = {m.topic for m in read_raw_messages(bag, replayer.publishers)}
        assert read == {"/header"}
        assert replayer.run().counts == {"/header": 3}
