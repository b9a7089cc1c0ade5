"""rclpy adapter: clouds and detections to messages and back, and CDR compatibility with bags."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from vision_msgs.msg import Detection3DArray  # noqa: E402

from dadt_ros.data.bags import cloud_data_to_msg  # noqa: E402
from dadt_ros.data.frame import Detections  # noqa: E402
from dadt_ros.data.ros_types import (  # noqa: E402
    DETECTION3D_ARRAY,
    POINT_CLOUD2,
    detections_to_msg,
    typestore,
)
from dadt_ros.nodes.ros_cloud import (  # noqa: E402
    MessageTypeError,
    cloud_to_msg,
    detections_to_ros,
    msg_class,
    msg_to_cloud,
    ns_to_stamp,
    ros_to_detections,
    stamp_to_ns,
)
from dadt_ros.pointcloud import cloud_to_xyzi, xyzi_to_cloud_fields  # noqa: E402


def make_cloud(num_points: int = 300, ring: bool = True):
    rng = np.random.default_rng(3)
    points = rng.normal(0, 20, (num_points, 4)).astype(np.float32)
    rings = rng.integers(0, 64, num_points) if ring else None
    return xyzi_to_cloud_fields(points, rings, frame_id="lidar_top", stamp_ns=1_234_567_890_123)


def make_detections() -> Detections:
    return Detections(
        np.array([[10.0, -2.0, -0.7, 4.2, 1.8, 1.5, 2.9], [3.0, 4.0, -1.0, 0.7, 0.6, 1.8, -3.0]]),
        ["Car", "Pedestrian"],
        [0.93, 0.41],
    )


def test_cloud_round_trip_keeps_every_field():
    cloud = make_cloud()
    msg = cloud_to_msg(cloud)
    assert isinstance(msg, PointCloud2)
    assert msg.header.frame_id == "lidar_top" and stamp_to_ns(msg.header.stamp) == 1_234_567_890_123
    assert msg_to_cloud(msg) == cloud
    points, info = cloud_to_xyzi(msg)  # the decoder reads rclpy messages directly
    assert points.shape == (300, 4) and info.ring_field == "ring"


def test_rclpy_and_bag_serialisations_decode_to_each_other():
    """Replay publishes bag bytes to rclpy subscribers and the recorder stores rclpy bytes."""
    cloud = make_cloud(ring=False)
    bag_bytes = bytes(typestore().serialize_cdr(cloud_data_to_msg(cloud), POINT_CLOUD2))
    assert msg_to_cloud(deserialize_message(bag_bytes, PointCloud2)) == cloud
    from_rclpy = typestore().deserialize_cdr(serialize_message(cloud_to_msg(cloud)), POINT_CLOUD2)
    assert msg_to_cloud(from_rclpy) == cloud

    dets = make_detections()
    stored = detections_to_msg(
        dets.boxes, dets.names, dets.scores, stamp_ns=5, frame_id="lidar_top"
    )
    decoded = deserialize_message(
        bytes(typestore().serialize_cdr(stored, DETECTION3D_ARRAY)), Detection3DArray
    )
    back = ros_to_detections(decoded)
    np.testing.assert_allclose(back.boxes, dets.boxes, atol=1e-9)
    assert list(back.names) == ["Car", "Pedestrian"]


def test_detections_round_trip():
    dets = make_detections()
    msg = detections_to_ros(dets, stamp_ns=2_000_000_001, frame_id="velodyne")
    assert isinstance(msg, Detection3DArray)
    assert stamp_to_ns(msg.header.stamp) == 2_000_000_001
    assert all(d.header.frame_id == "velodyne" for d in msg.detections)
    back = ros_to_detections(deserialize_message(serialize_message(msg), Detection3DArray))
    np.testing.assert_allclose(back.boxes, dets.boxes, atol=1e-9)
    np.testing.assert_allclose(back.scores, dets.scores)
    assert list(back.names) == list(dets.names)


def test_detections_carry_a_per_frame_id_and_an_unknown_covariance():
    msg = detections_to_ros(make_detections(), stamp_ns=2_000_000_001, frame_id="velodyne")
    ids = [d.id for d in msg.detections]
    assert ids == ["2000000001/0", "2000000001/1"]  # unique within and across frames
    again = detections_to_ros(make_detections(), stamp_ns=2_100_000_001, frame_id="velodyne")
    assert not set(ids) & {d.id for d in again.detections}
    for detection in msg.detections:
        covariance = np.asarray(detection.results[0].pose.covariance)
        assert covariance.shape == (36,) and covariance[0] == -1.0  # "unknown", not "exact"
        assert not covariance[1:].any()
    decoded = deserialize_message(serialize_message(msg), Detection3DArray)
    assert decoded.detections[0].id == "2000000001/0"
    assert decoded.detections[0].results[0].pose.covariance[0] == -1.0


def test_empty_detections():
    msg = detections_to_ros(Detections(), stamp_ns=0, frame_id="velodyne")
    assert len(msg.detections) == 0 and len(ros_to_detections(msg)) == 0


def test_stamps_round_trip():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789):
        assert stamp_to_ns(ns_to_stamp(ns)) == ns


def test_msg_class_resolves_and_rejects():
    assert msg_class("sensor_msgs/msg/PointCloud2") is PointCloud2
    assert msg_class("vision_msgs/msg/Detection3DArray") is Detection3DArray
    for bad in ("PointCloud2", "sensor_msgs/PointCloud2", "a/msg/b/c", "no_such_pkg/msg/Thing"):
        with pytest.raises(MessageTypeError):
            msg_class(bad)
    with pytest.raises(MessageTypeError, match="no Python class"):
        msg_class("sensor_msgs/msg/NoSuchType")
