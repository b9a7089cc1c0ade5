"""A full disk while the adaptation node persists labelled frames (a fault hook in its frame
writer, see faulty_adaptation_node.py): the frames that hit it are not acknowledged and are
counted in /diagnostics, the node stays up, and a restart finds every frame acknowledged."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from adaptation_data import PERIOD_NS, START_NS, sensor_frames, tiny_checkpoint
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import collecting, ros_env, ros_process
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from test_adaptation_node import (
    STATUS,
    acknowledged,
    adaptation_argv,
    diagnostics_of,
    wait_for_subscribers,
    wait_status,
)
from vision_msgs.msg import Detection3DArray

from dadt_ros.data.frame import Detections
from dadt_ros.nodes.qos import detections_qos
from dadt_ros.nodes.ros_cloud import cloud_to_msg, detections_to_ros
from dadt_ros.pointcloud import xyzi_to_cloud_fields
from dadt_ros.runtime.frame_buffer import FrameBuffer

HOOKED_NODE = Path(__file__).with_name("faulty_adaptation_node.py")


def test_disk_full_frames_are_not_acknowledged_and_nothing_acknowledged_is_lost(
    ros_domain, tmp_path
):
    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    buffer_dir, flag = tmp_path / "buffer", tmp_path / "disk_full"
    frame = sensor_frames(1, seed=3)[0]
    argv = [sys.executable, str(HOOKED_NODE), *adaptation_argv(checkpoint, buffer_dir)[3:]]
    argv += ["-p", "train_every_n:=0"]
    env = ros_env(DADT_FAULT_DISK_FULL=str(flag))
    topics = {STATUS: String, "/diagnostics": DiagnosticArray}
    with (
        collecting(topics) as collector,
        ros_process(
            argv, ready="ready:", ready_timeout=60, env=env, stop_signal=signal.SIGTERM
        ) as node,
    ):
        clouds = collector.node.create_publisher(PointCloud2, "/points", 10)
        labels = collector.node.create_publisher(Detection3DArray, "/labels", detections_qos())
        wait_for_subscribers(collector, {"/points": 1, "/labels": 1})

        def send(index: int) -> None:
            stamp = START_NS + index * PERIOD_NS
            detections = Detections(frame.boxes, list(frame.names), [1.0] * len(frame.boxes))
            labels.publish(detections_to_ros(detections, stamp_ns=stamp, frame_id="lidar"))
            cloud = xyzi_to_cloud_fields(frame.points, frame_id="lidar", stamp_ns=stamp)
            clouds.publish(cloud_to_msg(cloud))
            time.sleep(0.1)

        for index in range(3):
            send(index)
        wait_status(collector, lambda s: s["acknowledged"] == 3, 30)
        flag.touch()  # the disk is full
        for index in range(3, 5):
            send(index)
        status = wait_status(collector, lambda s: s["rejected_frames"].get("disk_full") == 2, 30)
        assert status["acknowledged"] == 3 and status["buffer_size"] == 3
        flag.unlink()  # space again
        send(5)
        status = wait_status(collector, lambda s: s["acknowledged"] == 4, 30)
        assert status["rejected_frames"] == {"disk_full": 2}
        collector.wait_until(
            lambda c: diagnostics_of(c, "dadt_adaptation").get("frames_rejected") == "2", 10
        )
        values = diagnostics_of(collector, "dadt_adaptation")
        assert values["frames_rejected/disk_full"] == "2"
        assert node.proc.poll() is None
    acks = acknowledged(node.output())
    assert sorted(acks) == [0, 1, 2, 3]
    expected = sorted(START_NS + i * PERIOD_NS for i in (0, 1, 2, 5))
    assert sorted(acks.values()) == expected

    reopened = FrameBuffer(buffer_dir)
    assert reopened.recovered_bad == 0, dict(reopened.quarantined)
    assert sorted(reopened.stamps()) == expected
    assert len(reopened.frames()) == 4
    assert not list(buffer_dir.glob(".*.tmp"))
