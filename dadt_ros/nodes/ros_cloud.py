"""rclpy messages <-> the ROS-free containers: PointCloud2Data, Detections, stamps, type names.

The conversions reuse :mod:`dadt_ros.pointcloud` and :mod:`dadt_ros.data.ros_types` with rclpy's
generated classes in place of the rosbags dataclasses, so a message built here serialises to the
same CDR bytes as one written to a bag.
"""

from __future__ import annotations

import array
import importlib
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header
from vision_msgs.msg import Detection3DArray

from dadt_ros.data.frame import Detections
from dadt_ros.data.ros_types import detections_to_msg, msg_to_boxes
from dadt_ros.pointcloud import (
    HeaderData,
    PointCloud2Data,
    PointFieldData,
    TimeData,
    ns_to_time,
    time_to_ns,
)


class MessageTypeError(ValueError):
    """A message type name that is malformed or has no Python message class installed."""


def msg_class(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Type`` (what bags and the graph report)."""
    package, sep, rest = type_name.partition("/")
    kind, sep2, name = rest.partition("/")
    if not (sep and sep2 and package and kind and name) or "/" in name:
        raise MessageTypeError(f"message type {type_name!r} is not of the form pkg/msg/Type")
    try:
        module = importlib.import_module(f"{package}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise MessageTypeError(f"no Python class for {type_name} installed ({exc})") from exc


def stamp_to_ns(stamp: Time) -> int:
    return time_to_ns(stamp)


def ns_to_stamp(stamp_ns: int) -> Time:
    time = ns_to_time(stamp_ns)
    return Time(sec=time.sec, nanosec=time.nanosec)


def cloud_to_msg(cloud: PointCloud2Data) -> PointCloud2:
    """A sensor_msgs/PointCloud2 of an encoded cloud (``data`` copied once)."""
    stamp = cloud.header.stamp
    return PointCloud2(
        header=Header(
            stamp=Time(sec=stamp.sec, nanosec=stamp.nanosec), frame_id=cloud.header.frame_id
        ),
        height=cloud.height,
        width=cloud.width,
        fields=[
            PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
            for f in cloud.fields
        ],
        is_bigendian=cloud.is_bigendian,
        point_step=cloud.point_step,
        row_step=cloud.row_step,
        # array.array('B') is the field's own type: assigning it skips a per-byte check.
        data=array.array("B", cloud.data),
        is_dense=cloud.is_dense,
    )


def msg_to_cloud(msg: Any) -> PointCloud2Data:
    """The PointCloud2Data of a PointCloud2 message (rclpy or duck-typed)."""
    return PointCloud2Data(
        header=HeaderData(
            stamp=TimeData(sec=int(msg.header.stamp.sec), nanosec=int(msg.header.stamp.nanosec)),
            frame_id=str(msg.header.frame_id),
        ),
        height=int(msg.height),
        width=int(msg.width),
        fields=[
            PointFieldData(str(f.name), int(f.offset), int(f.datatype), int(f.count))
            for f in msg.fields
        ],
        is_bigendian=bool(msg.is_bigendian),
        point_step=int(msg.point_step),
        row_step=int(msg.row_step),
        data=bytes(msg.data),
        is_dense=bool(msg.is_dense),
    )


#: Pose covariance "unknown": element 0 is -1 (the ROS convention sensor_msgs documents for
#: an estimate that has none); the detector gives no uncertainty, and all zeros would claim an
#: exact pose.
UNKNOWN_COVARIANCE = np.array([-1.0] + [0.0] * 35)


def detection_id(stamp_ns: int, index: int) -> str:
    """``Detection3D.id`` of the ``index``-th detection of the frame at ``stamp_ns``: unique per
    frame and detection (no tracker: the same object in two frames gets two ids)."""
    return f"{stamp_ns}/{index}"


def detections_to_ros(detections: Detections, *, stamp_ns: int, frame_id: str) -> Detection3DArray:
    """A vision_msgs/Detection3DArray of ``detections`` (box mapping of ros_types), each with
    its :func:`detection_id` and an unknown pose covariance."""
    msg = detections_to_msg(
        detections.boxes,
        detections.names,
        detections.scores,
        stamp_ns=stamp_ns,
        frame_id=frame_id,
        msg_class=msg_class,
    )
    for index, detection in enumerate(msg.detections):
        detection.id = detection_id(stamp_ns, index)
        for result in detection.results:
            result.pose.covariance = UNKNOWN_COVARIANCE
    return msg


def ros_to_detections(msg: Any) -> Detections:
    """Detections of a Detection3DArray message."""
    boxes, names, scores = msg_to_boxes(msg)
    return Detections(boxes, names, scores)
