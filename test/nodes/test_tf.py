"""TF in the nodes: labels published in base_link are moved into their cloud's frame with the
static base_link -> velodyne transform from /tf_static (latched), buffered in the cloud's frame
and trained on (the run's mount height from the same transform); labels that arrive before any
transform are rejected and counted. Detections in a target_frame, z_shift from the mount."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("tf2_msgs")

from adaptation_data import PERIOD_NS, START_NS, sensor_frames, tiny_checkpoint
from geometry_msgs.msg import TransformStamped
from ros_harness import call_service, collecting, namespaced_node, ros_process, scaled
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage
from vision_msgs.msg import Detection3DArray

from dadt_ros.data.frame import Detections
from dadt_ros.nodes.qos import detections_qos
from dadt_ros.nodes.ros_cloud import cloud_to_msg, detections_to_ros
from dadt_ros.nodes.transforms import _tf_static_qos, transform_boxes
from dadt_ros.pointcloud import xyzi_to_cloud_fields
from dadt_ros.runtime.frame_buffer import FrameBuffer

NS = f"/tf_test_{os.getpid()}"
STATUS = f"{NS}/dadt_adaptation/status"
MOUNT = (1.2, -0.1, 1.8, 0.05)  # velodyne in base_link: x, y, z, yaw


def static_transform() -> TransformStamped:
    msg = TransformStamped()
    msg.header.frame_id, msg.child_frame_id = "base_link", "velodyne"
    x, y, z, yaw = MOUNT
    msg.transform.translation.x, msg.transform.translation.y = x, y
    msg.transform.translation.z = z
    msg.transform.rotation.z, msg.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return msg


def velodyne_in_base_link() -> np.ndarray:
    x, y, z, yaw = MOUNT
    out = np.eye(4)
    out[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    out[:3, 3] = (x, y, z)
    return out


def last_status(collector) -> dict:
    messages = collector.messages(STATUS)
    return json.loads(messages[-1].msg.data) if messages else {}


def wait_status(collector, predicate, timeout: float) -> dict:
    collector.wait_until(lambda c: bool(last_status(c)) and predicate(last_status(c)), timeout)
    status = last_status(collector)
    assert status and predicate(status), f"status never matched: {status}"
    return status


def test_labels_in_base_link_are_transformed_buffered_in_the_cloud_frame_and_train(
    ros_domain, tmp_path: Path
):
    frames = sensor_frames(7)
    buffer_dir = tmp_path / "buffer"
    params = [
        f"checkpoint:={tiny_checkpoint(tmp_path / 'v0.pt')}",
        f"buffer_dir:={buffer_dir}",
        "qos:=reliable",
        "train_every_n:=0",
        "steps:=4",
        "batch_size:=2",
        "validations:=1",
        "source_beams:=32",
        "worker_nice:=0",
        "ground_frame:=base_link",  # the run's mount height from TF
    ]
    to_base = velodyne_in_base_link()
    with (
        collecting({STATUS: String}) as collector,
        ros_process(
            namespaced_node("adaptation_node", NS, *params), ready="ready:", ready_timeout=60
        ) as adaptation,
    ):
        node = collector.node
        clouds = node.create_publisher(PointCloud2, f"{NS}/points", 10)
        labels = node.create_publisher(Detection3DArray, f"{NS}/labels", detections_qos())
        deadline = time.monotonic() + scaled(20)
        while (
            node.count_subscribers(f"{NS}/points") < 1 or node.count_subscribers("/tf_static") < 1
        ):
            assert time.monotonic() < deadline, "the adaptation node never subscribed"
            time.sleep(0.05)

        def publish(index: int) -> None:
            frame = frames[index]
            stamp = START_NS + index * PERIOD_NS
            in_base = transform_boxes(frame.boxes, to_base)
            detections = Detections(in_base, list(frame.names), [1.0] * len(in_base))
            labels.publish(detections_to_ros(detections, stamp_ns=stamp, frame_id="base_link"))
            cloud = xyzi_to_cloud_fields(frame.points, frame_id="velodyne", stamp_ns=stamp)
            clouds.publish(cloud_to_msg(cloud))
            time.sleep(0.05)

        publish(0)  # before any transform: refused, counted
        wait_status(collector, lambda s: s["rejected_labels"].get("no_transform") == 1, 20)
        # Latched, as tf2_ros's static broadcaster sends it: published once, before it is read.
        tf_static = node.create_publisher(TFMessage, "/tf_static", _tf_static_qos())
        tf_static.publish(TFMessage(transforms=[static_transform()]))
        time.sleep(0.5)
        for index in range(1, len(frames)):
            publish(index)
        status = wait_status(collector, lambda s: s["acknowledged"] == len(frames) - 1, 30)
        assert status["rejected_labels"] == {"no_transform": 1}

        stored = {f.stamp_ns: f for f in FrameBuffer(buffer_dir).frames()}
        for index in range(1, len(frames)):
            frame = stored[START_NS + index * PERIOD_NS]
            np.testing.assert_allclose(frame.boxes, frames[index].boxes, atol=1e-4)

        answer = call_service(node, Trigger, f"{NS}/dadt_adaptation/adapt", Trigger.Request())
        assert answer.success, answer.message
        status = wait_status(collector, lambda s: (s.get("last_run") or {}).get("status"), 180)
    assert status["last_run"]["status"] in ("accepted", "rejected"), status["last_run"]
    assert "target_mount_height 1.800 m from TF (base_link -> velodyne)" in adaptation.output()


def test_detections_in_target_frame_with_the_mount_height_from_tf(ros_domain, tmp_path: Path):
    import torch

    from dadt_ros.beams.mounting import HeightShiftedModel
    from dadt_ros.models import load_checkpoint
    from dadt_ros.models.checkpoint import save_checkpoint
    from dadt_ros.nodes.ros_cloud import stamp_to_ns
    from dadt_ros.train.synthetic import synthetic_frames

    model, meta = load_checkpoint(tiny_checkpoint(tmp_path / "tiny.pt"))
    checkpoint = tmp_path / "p40.pt"  # a model trained on a Pandar40, mounted 1.6 m up
    save_checkpoint(
        checkpoint, model, config=meta.config, sensor="pandar40", data_summary={}, extra={}
    )
    points = synthetic_frames(1, seed=4, x_range=(3, 23), y_range=(-10, 10))[0].points
    lidar_in_base = np.eye(4)
    yaw = 0.1
    lidar_in_base[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    lidar_in_base[:3, 3] = (1.0, 0.0, 2.1)  # 2.1 m above the road: z_shift 0.5
    with torch.no_grad():
        expected = HeightShiftedModel(model, 0.5).predict([points.copy()], 0.0)[0]
    expected_boxes = transform_boxes(expected.boxes, lidar_in_base)

    mount = TransformStamped()
    mount.header.frame_id, mount.child_frame_id = "base_link", "lidar"
    mount.transform.translation.x, mount.transform.translation.z = 1.0, 2.1
    mount.transform.rotation.z, mount.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    params = (
        f"checkpoint:={checkpoint}",
        "qos:=reliable",
        "score_threshold:=0.0",
        "target_frame:=base_link",
        "ground_frame:=base_link",
    )
    detections = f"{NS}/detections"
    with (
        collecting({detections: Detection3DArray}) as collector,
        ros_process(namespaced_node("inference_node", NS, *params), ready="ready: serving") as node,
    ):
        tf_static = collector.node.create_publisher(TFMessage, "/tf_static", _tf_static_qos())
        tf_static.publish(TFMessage(transforms=[mount]))
        clouds = collector.node.create_publisher(PointCloud2, f"{NS}/points", 10)

        def in_base_link(c) -> list:
            return [m.msg for m in c.messages(detections) if m.msg.header.frame_id == "base_link"]

        deadline = time.monotonic() + scaled(20)
        stamp = 1_000
        while not in_base_link(collector):  # the first clouds may beat the latched transform
            assert time.monotonic() < deadline, "no detections in base_link"
            stamp += 1
            msg = xyzi_to_cloud_fields(points, frame_id="lidar", stamp_ns=stamp)
            clouds.publish(cloud_to_msg(msg))
            collector.wait_until(
                lambda c, s=stamp: any(
                    stamp_to_ns(m.msg.header.stamp) == s for m in c.messages(detections)
                ),
                5,
            )
        node.wait_for_line(r"lidar is 2\.100 m above base_link: z_shift \+0\.500 for pandar40")
        # One more, wholly after the transform came (the first may have met it half-way).
        last = stamp + 1
        clouds.publish(cloud_to_msg(xyzi_to_cloud_fields(points, frame_id="lidar", stamp_ns=last)))
        collector.wait_until(
            lambda c: any(stamp_to_ns(m.header.stamp) == last for m in in_base_link(c)), 10
        )
    msg = next(m for m in in_base_link(collector) if stamp_to_ns(m.header.stamp) == last)
    got = np.array(
        [
            [d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.center.position.z]
            for d in msg.detections
        ]
    )
    assert len(got) == len(expected_boxes) > 0
    order = np.lexsort(expected_boxes[:, :2].T[::-1])
    np.testing.assert_allclose(
        got[np.lexsort(got[:, :2].T[::-1])], expected_boxes[order, :3], atol=0.02
    )
