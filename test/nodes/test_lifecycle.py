"""Both nodes as managed (lifecycle) nodes: driven through the standard lifecycle services, they
load, subscribe, unsubscribe and unload on each transition; autostart=false waits unconfigured
and says so in /diagnostics; a failed configure leaves the node up and unconfigured."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("lifecycle_msgs")

from adaptation_data import tiny_checkpoint  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from ros_harness import call_service, collecting, namespaced_node, ros_process, scaled  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from vision_msgs.msg import Detection3DArray  # noqa: E402

from dadt_ros.nodes.ros_cloud import cloud_to_msg, stamp_to_ns  # noqa: E402
from dadt_ros.pointcloud import xyzi_to_cloud_fields  # noqa: E402
from dadt_ros.train.synthetic import synthetic_frames  # noqa: E402

POINTS = synthetic_frames(1, seed=4, x_range=(3, 23), y_range=(-10, 10))[0].points


#: Every name of these tests lives here: a test of another checkout on the same machine that
#: drew the same ROS_DOMAIN_ID cannot add subscribers to what these tests count.
NS = f"/lifecycle_test_{os.getpid()}"


def managed_argv(module: str, *params: str) -> list[str]:
    return namespaced_node(module, NS, "autostart:=false", "qos:=reliable", *params)


def state_of(collector, node: str) -> int:
    return call_service(
        collector.node, GetState, f"{NS}/{node}/get_state", GetState.Request()
    ).current_state.id


def change(collector, node: str, transition: int) -> bool:
    request = ChangeState.Request(transition=Transition(id=transition))
    return call_service(collector.node, ChangeState, f"{NS}/{node}/change_state", request).success


def wait_subscribers(collector, topic: str, count: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + scaled(timeout)
    while collector.node.count_subscribers(topic) != count:
        assert time.monotonic() < deadline, f"{topic}: never {count} subscriber(s)"
        time.sleep(0.05)


def newest_status(collector, prefix: str):
    for item in reversed(collector.messages("/diagnostics")):
        for status in item.msg.status:
            if status.hardware_id == f"{NS}/{prefix}":  # this test's node, by its full name
                return status
    return None


def wait_level(collector, prefix: str, level: bytes, timeout: float = 6.0):
    def matches(c) -> bool:
        status = newest_status(c, prefix)
        return status is not None and status.level == level

    collector.wait_until(matches, timeout)
    status = newest_status(collector, prefix)
    assert status is not None and status.level == level, f"diagnostics: {status}"
    return status


def detections_for(collector, publisher, stamp: int, timeout: float = 10.0) -> bool:
    msg = cloud_to_msg(xyzi_to_cloud_fields(POINTS, frame_id="lidar", stamp_ns=stamp))
    publisher.publish(msg)
    return collector.wait_until(
        lambda c: (
            stamp in {stamp_to_ns(m.msg.header.stamp) for m in c.messages(f"{NS}/detections")}
        ),
        timeout,
    )


def test_inference_node_walks_the_lifecycle_through_its_services(ros_domain, tmp_path: Path):
    checkpoint = tiny_checkpoint(tmp_path / "v1.pt")
    topics = {f"{NS}/detections": Detection3DArray, "/diagnostics": DiagnosticArray}
    node = "dadt_inference"
    with collecting(topics) as collector:
        clouds = collector.node.create_publisher(PointCloud2, f"{NS}/points", 10)
        argv = managed_argv("inference_node", f"checkpoint:={checkpoint}", "score_threshold:=0.0")
        with ros_process(argv, ready="waiting unconfigured") as process:
            assert state_of(collector, node) == State.PRIMARY_STATE_UNCONFIGURED
            status = wait_level(collector, "dadt_inference", DiagnosticStatus.ERROR)
            assert status.message == "no model loaded"
            assert collector.node.count_subscribers(f"{NS}/points") == 0

            assert change(collector, node, Transition.TRANSITION_CONFIGURE)
            assert state_of(collector, node) == State.PRIMARY_STATE_INACTIVE
            assert collector.node.count_subscribers(f"{NS}/points") == 0  # inactive: not listening
            status = wait_level(collector, "dadt_inference", DiagnosticStatus.OK)
            assert status.message == "inactive"

            assert change(collector, node, Transition.TRANSITION_ACTIVATE)
            process.wait_for_line(r"ready: serving")
            wait_subscribers(collector, f"{NS}/points", 1)
            assert detections_for(collector, clouds, 1_000)

            assert change(collector, node, Transition.TRANSITION_DEACTIVATE)
            wait_subscribers(collector, f"{NS}/points", 0)
            assert change(collector, node, Transition.TRANSITION_ACTIVATE)  # again
            wait_subscribers(collector, f"{NS}/points", 1)
            assert detections_for(collector, clouds, 2_000)
            assert change(collector, node, Transition.TRANSITION_DEACTIVATE)

            assert change(collector, node, Transition.TRANSITION_CLEANUP)
            assert state_of(collector, node) == State.PRIMARY_STATE_UNCONFIGURED
            wait_level(collector, "dadt_inference", DiagnosticStatus.ERROR)
            assert change(collector, node, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
            assert state_of(collector, node) == State.PRIMARY_STATE_FINALIZED
    assert "cleaned up: model unloaded" in process.output()


def test_a_failed_configure_leaves_the_node_up_and_unconfigured(ros_domain, tmp_path: Path):
    with collecting({"/diagnostics": DiagnosticArray}) as collector:
        argv = managed_argv("inference_node", f"checkpoint:={tmp_path / 'missing.pt'}")
        with ros_process(argv, ready="waiting unconfigured") as process:
            assert not change(collector, "dadt_inference", Transition.TRANSITION_CONFIGURE)
            process.wait_for_line(r"configure failed: .*missing\.pt")
            state = state_of(collector, "dadt_inference")
            assert state == State.PRIMARY_STATE_UNCONFIGURED
            wait_level(collector, "dadt_inference", DiagnosticStatus.ERROR)


def refused_while_inactive(collector, node: str) -> None:
    """Configured but inactive: ~/adapt answers why not, an Adapt goal is rejected."""
    from dadt_interfaces.action import Adapt
    from rclpy.action import ActionClient
    from std_srvs.srv import Trigger

    answer = call_service(collector.node, Trigger, f"{NS}/{node}/adapt", Trigger.Request())
    assert not answer.success and "not active" in answer.message, answer.message
    client = ActionClient(collector.node, Adapt, f"{NS}/{node}/adapt")
    try:
        assert client.wait_for_server(timeout_sec=scaled(10)), "no Adapt action server"
        future = client.send_goal_async(Adapt.Goal())
        deadline = time.monotonic() + scaled(10)
        while not future.done():
            assert time.monotonic() < deadline, "no answer to the Adapt goal"
            time.sleep(0.05)
        assert not future.result().accepted
    finally:
        client.destroy()


def test_adaptation_node_walks_the_lifecycle_through_its_services(ros_domain, tmp_path: Path):
    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    node = "dadt_adaptation"
    params = (f"checkpoint:={checkpoint}", f"buffer_dir:={tmp_path / 'buffer'}")
    with collecting({"/diagnostics": DiagnosticArray}) as collector:
        with ros_process(managed_argv("adaptation_node", *params), ready="waiting unconfigured"):
            assert state_of(collector, node) == State.PRIMARY_STATE_UNCONFIGURED
            status = wait_level(collector, "dadt_adaptation", DiagnosticStatus.ERROR)
            assert status.message == "no model loaded"
            assert change(collector, node, Transition.TRANSITION_CONFIGURE)
            assert (tmp_path / "buffer").is_dir()  # configure opened the buffer
            assert collector.node.count_subscribers(f"{NS}/labels") == 0
            refused_while_inactive(collector, node)
            assert change(collector, node, Transition.TRANSITION_ACTIVATE)
            wait_subscribers(collector, f"{NS}/labels", 1)
            wait_subscribers(collector, f"{NS}/points", 1)
            wait_level(collector, "dadt_adaptation", DiagnosticStatus.OK)
            assert change(collector, node, Transition.TRANSITION_DEACTIVATE)
            wait_subscribers(collector, f"{NS}/labels", 0)
            refused_while_inactive(collector, node)
            assert change(collector, node, Transition.TRANSITION_CLEANUP)
            wait_level(collector, "dadt_adaptation", DiagnosticStatus.ERROR)
            assert change(collector, node, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
            assert state_of(collector, node) == State.PRIMARY_STATE_FINALIZED
