"""Bringup's facts: readiness from the graph (types of a node's publishers, subscriptions and
services, and matched readers) and model swaps from the detector's ``swaps_json`` diagnostic."""

from __future__ import annotations

import json
import threading

import pytest

pytest.importorskip("rclpy")

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger
from vision_msgs.msg import Detection3DArray

from dadt_ros.bringup.graph import (
    CLOUD,
    DETECTIONS,
    TRIGGER,
    Endpoints,
    matched,
    missing_endpoints,
)
from dadt_ros.bringup.summary import swap_lines
from dadt_ros.nodes.inference_node import swap_entry
from dadt_ros.runtime.model_holder import SwapRecord


@pytest.fixture
def context(ros_domain):
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    yield context
    rclpy.try_shutdown(context=context)


def wait(predicate, timeout: float = 20.0) -> bool:
    done = threading.Event()
    for _ in range(int(timeout / 0.05)):
        if predicate():
            return True
        done.wait(0.05)
    return predicate()


def test_a_node_is_ready_once_its_endpoints_are_on_the_graph(context):
    watcher = rclpy.create_node("watcher", context=context)
    wanted = Endpoints("probe", publishes=(DETECTIONS,), subscribes=(CLOUD,), services=(TRIGGER,))
    try:
        assert missing_endpoints(watcher, wanted) == ["node probe"]
        probe = rclpy.create_node("probe", namespace="/robot1", context=context)
        probe.create_subscription(PointCloud2, "points", lambda _: None, 10)
        assert wait(lambda: missing_endpoints(watcher, wanted) != ["node probe"])
        assert wait(
            lambda: (
                missing_endpoints(watcher, wanted)
                == [f"publisher {DETECTIONS}", f"service {TRIGGER}"]
            )
        ), missing_endpoints(watcher, wanted)
        probe.create_publisher(Detection3DArray, "detections", 10)
        probe.create_service(Trigger, "~/reload", lambda req, resp: resp)
        assert wait(lambda: missing_endpoints(watcher, wanted) == [])
        # Readers matched: a publisher and enough subscribers on the resolved name.
        assert not matched(watcher, {"/robot1/points": 1})  # subscribers, but no publisher
        watcher.create_publisher(PointCloud2, "/robot1/points", 10)
        assert wait(lambda: matched(watcher, {"/robot1/points": 1}))
        assert not matched(watcher, {"/robot1/points": 2})
        probe.destroy_node()
    finally:
        watcher.destroy_node()


def test_swaps_come_from_the_diagnostic_entries():
    records = [
        SwapRecord("adapt-0001", "v0", "update", 0.0, validated_s=0.0123, gap_s=0.0456),
        SwapRecord("v0", "adapt-0001", "rollback", 1.0, gap_s=0.01),
        SwapRecord("adapt-0002", "v0", "update", 2.0, validated_s=0.2),
    ]
    values = {"swaps_json": json.dumps([swap_entry(r) for r in records])}
    assert swap_lines(values) == [
        "swap v0 -> adapt-0001: validated in 12 ms, 45.6 ms between the last frame on the old "
        "model and the first on it",
        "swap v0 -> adapt-0002: validated in 200 ms, no frame ran on it before the end",
    ]
    assert swap_lines({}) == []
    assert swap_lines({"swaps_json": "{oops"}) == [
        "swaps: unreadable swaps_json diagnostic '{oops'"
    ]


def test_node_remaps_send_relative_names_where_bringup_looks(context):
    from dadt_ros.bringup.processes import node_argv

    argv = node_argv("inference_node", [], {})
    ros_args = argv[argv.index("--ros-args") :]
    node = rclpy.create_node("remapped", context=context, cli_args=ros_args)
    try:
        relative = node.create_publisher(Detection3DArray, "detections", 10)
        absolute = node.create_publisher(Detection3DArray, "/dadt/detections", 10)
        cloud = node.create_subscription(PointCloud2, "points", lambda _: None, 10)
        assert relative.topic_name == absolute.topic_name == "/dadt/detections"
        assert cloud.topic_name == "/points"
    finally:
        node.destroy_node()
