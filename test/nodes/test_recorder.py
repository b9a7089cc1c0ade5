"""``dadt record``: what is published ends up in the bag, types come from the graph, and SIGINT,
SIGTERM or --duration close the bag cleanly."""

from __future__ import annotations

import signal
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.signals import SignalHandlerOptions
from ros_harness import ros_env, ros_process, same_payload, scaled, tool_command
from std_msgs.msg import Header
from vision_msgs.msg import Detection3DArray
from visualization_msgs.msg import MarkerArray

from dadt_ros.cli import main
from dadt_ros.data.bags import (
    bag_info,
    read_bag,
    read_detections,
    read_raw_messages,
    write_bag,
)
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.nodes.markers import detections_to_markers
from dadt_ros.nodes.ros_cloud import detections_to_ros, ns_to_stamp

START_NS = 1_600_000_000_000_000_000


@pytest.fixture
def small_bag(tmp_path: Path) -> Path:
    rng = np.random.default_rng(1)
    frames = [
        LabelledFrame(
            frame_id=str(i),
            points=rng.normal(0, 10, (400, 4)).astype(np.float32),
            boxes=np.array([[4.0, i, -1.0, 4.0, 1.8, 1.5, 0.2]]),
            names=["Car"],
            stamp_ns=START_NS + i * 100_000_000,
        )
        for i in range(5)
    ]
    return write_bag(tmp_path / "source.mcap", frames).path


def same_payloads(recorded: Path, source: Path, topic: str) -> bool:
    got, sent = ([m.data for m in read_raw_messages(bag, [topic])] for bag in (recorded, source))
    return len(got) == len(sent) and all(map(same_payload, got, sent))


@contextmanager
def publisher_node(topics: dict[str, type]):
    """An in-process node with a reliable publisher per topic."""
    ros_env()  # refuses the default domain
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_publisher", context=context)
    try:
        yield {topic: node.create_publisher(cls, topic, 10) for topic, cls in topics.items()}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def wait_for_subscribers(publishers, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + scaled(timeout)
    while not all(p.get_subscription_count() for p in publishers):
        assert time.monotonic() < deadline, "the recorder never subscribed"
        time.sleep(0.02)


def test_record_a_replay_then_sigterm(ros_domain, small_bag, tmp_path):
    out = tmp_path / "recorded.mcap"
    with (
        ros_process(
            tool_command("record", "--out", str(out), "--topics", "/points", "/labels", "/nothing"),
            ready="recording",
            stop_signal=signal.SIGTERM,
        ) as recorder,
        ros_process(
            tool_command("replay", str(small_bag), "--rate", "0", "--wait-subscribers", "1"),
            ready="replaying",
        ) as replay,
    ):
        assert replay.wait(30) == 0
    assert same_payloads(out, small_bag, "/points")
    assert same_payloads(out, small_bag, "/labels")
    recorded, source = list(read_bag(out)), list(read_bag(small_bag))
    assert [f.stamp_ns for f in recorded] == [f.stamp_ns for f in source]
    for got, sent in zip(recorded, source, strict=True):
        np.testing.assert_array_equal(got.points, sent.points)
        np.testing.assert_allclose(got.boxes, sent.boxes)
    output = recorder.output()
    assert "subscribed /points (sensor_msgs/msg/PointCloud2)" in output
    assert "/nothing" in output and "never published" in output


def test_detections_and_markers_from_the_graph_then_sigint(ros_domain, tmp_path):
    out = tmp_path / "detections.mcap"
    dets = Detections(np.array([[8.0, 1.0, -0.8, 4.0, 1.8, 1.5, 0.4]]), ["Car"], [0.87])
    stamps = [START_NS + i * 100_000_000 for i in range(3)]
    topics = {"/dadt/detections": Detection3DArray, "/dadt/markers": MarkerArray}
    with (
        ros_process(
            tool_command("record", "--out", str(out), "--topics", *topics),
            ready="recording",
            stop_signal=signal.SIGINT,
        ) as recorder,
        publisher_node(topics) as publishers,
    ):
        wait_for_subscribers(publishers.values())
        for stamp in stamps:
            msg = detections_to_ros(dets, stamp_ns=stamp, frame_id="velodyne")
            publishers["/dadt/detections"].publish(msg)
            header = Header(stamp=ns_to_stamp(stamp), frame_id="velodyne")
            publishers["/dadt/markers"].publish(detections_to_markers(dets, header))
        for publisher in publishers.values():
            assert publisher.wait_for_all_acked(Duration(seconds=10))
    recorded = read_detections(out)
    assert sorted(recorded) == stamps
    np.testing.assert_allclose(recorded[stamps[0]].boxes, dets.boxes)
    markers = bag_info(out)["topics"]["/dadt/markers"]
    assert (markers["type"], markers["count"]) == ("visualization_msgs/msg/MarkerArray", 3)
    assert "subscribed /dadt/markers (visualization_msgs/msg/MarkerArray)" in recorder.output()


def test_duration_ends_recording_with_a_readable_bag(ros_domain, tmp_path):
    out = tmp_path / "empty.mcap"
    with ros_process(
        tool_command("record", "--out", str(out), "--topics", "/nothing", "--duration", "0.5"),
        ready="recording",
    ) as recorder:
        assert recorder.wait(20) == 0
    assert bag_info(out)["messages"] == 0
    assert "recorded 0 messages" in recorder.output()


def test_existing_output_is_refused(ros_domain, small_bag, capsys):
    assert main(["record", "--out", str(small_bag), "--topics", "/points"]) == 1
    assert "exists" in capsys.readouterr().err
    assert small_bag.stat().st_size > 0  # untouched
