"""ROS 2 message types without ROS: a rosbags typestore for Jazzy plus our own interfaces, and the
box <-> vision_msgs/Detection3DArray conversion.

Our message definitions are read from the repository's ``interfaces/<package>/msg/*.msg`` (the one
source of truth, also what colcon builds), or from ``$DADT_INTERFACES_DIR/<package>/msg`` when set
(point it at an install's ``share`` directory).

Box mapping (see :mod:`dadt_ros.boxes`): ``bbox.center.position`` is the box centre,
``bbox.center.orientation`` the quaternion of ``yaw`` about +z, ``bbox.size`` is (dx, dy, dz);
``results[0].hypothesis`` carries the class name and score. The builders take a ``msg_class``
lookup (type name -> class) and pass every field by keyword, so the same code builds rosbags
dataclasses and rclpy messages; the readers are duck-typed.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dadt_ros.boxes import as_boxes
from dadt_ros.paths import interface_msg_dir, interfaces_root

INTERFACE_PACKAGES: tuple[str, ...] = ("vision_msgs", "dadt_interfaces")
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
POINT_FIELD = "sensor_msgs/msg/PointField"
DETECTION3D_ARRAY = "vision_msgs/msg/Detection3DArray"

MsgClass = Callable[[str], type]


class RosTypesError(ValueError):
    """Our interface definitions cannot be found or parsed, or values cannot become a message."""


def interfaces_dir() -> Path:
    """``$DADT_INTERFACES_DIR`` when set, else the checkout's ``interfaces/`` or the installed
    packages' ``share/`` (:func:`dadt_ros.paths.interfaces_root`)."""
    env = os.environ.get("DADT_INTERFACES_DIR")
    root = Path(env) if env else interfaces_root()
    missing = [p for p in INTERFACE_PACKAGES if not any((root / p / "msg").glob("*.msg"))]
    if missing:
        raise RosTypesError(
            f"no .msg files for {', '.join(missing)} under {root} "
            "(set DADT_INTERFACES_DIR to a directory holding <package>/msg/*.msg)"
        )
    return root


def interface_msg_dirs() -> dict[str, Path]:
    """Package -> its ``msg/`` directory: under ``$DADT_INTERFACES_DIR`` when set, else in the
    checkout or the installed packages (:func:`dadt_ros.paths.interface_msg_dir`)."""
    env = os.environ.get("DADT_INTERFACES_DIR")
    if env:
        root = interfaces_dir()
        return {package: root / package / "msg" for package in INTERFACE_PACKAGES}
    dirs = {package: interface_msg_dir(package) for package in INTERFACE_PACKAGES}
    missing = [p for p, d in dirs.items() if not any(d.glob("*.msg"))]
    if missing:
        raise RosTypesError(
            f"no .msg files for {', '.join(missing)} in {', '.join(str(dirs[p]) for p in missing)}"
            " (set DADT_INTERFACES_DIR to a directory holding <package>/msg/*.msg)"
        )
    return dirs


@functools.cache
def typestore() -> Any:
    """The ROS 2 Jazzy typestore with vision_msgs and dadt_interfaces registered (built once)."""
    from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for package, msg_dir in interface_msg_dirs().items():
        for path in sorted(msg_dir.glob("*.msg")):
            try:
                types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
            except TypesysError as exc:
                raise RosTypesError(f"{path}: cannot parse message definition: {exc}") from exc
    store.register(types)
    return store


def store_class(name: str) -> type:
    """A typestore message class by full name (``pkg/msg/Type``): the rosbags ``msg_class``."""
    return typestore().types[name]


# ------------------------------------------------------------------------------ yaw <-> quat


def yaw_to_quaternion(yaw: np.ndarray | float) -> np.ndarray:
    """Quaternions ``(..., 4)`` as (x, y, z, w) for rotations of ``yaw`` radians about +z."""
    half = np.asarray(yaw, dtype=np.float64) / 2.0
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def quaternion_to_yaw(quaternion: np.ndarray) -> np.ndarray:
    """Yaw in ``(-pi, pi]`` of (x, y, z, w) quaternions ``(..., 4)``: the heading of the rotated
    +x axis projected on the ground plane (exact for pure-yaw rotations, any norm)."""
    q = np.asarray(quaternion, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


# ------------------------------------------------------------------------------ messages


def stamp_msg(stamp_ns: int, msg_class: MsgClass) -> Any:
    """A ``builtin_interfaces/Time`` of ``msg_class``'s types for ``stamp_ns``."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def header_msg(stamp_ns: int, frame_id: str, msg_class: MsgClass) -> Any:
    """A ``std_msgs/Header`` of ``msg_class``'s types."""
    return msg_class("std_msgs/msg/Header")(stamp=stamp_msg(stamp_ns, msg_class), frame_id=frame_id)


def detections_to_msg(
    boxes: np.ndarray,
    names: Any,
    scores: Any = None,
    *,
    stamp_ns: int,
    frame_id: str,
    msg_class: MsgClass = store_class,
) -> Any:
    """A vision_msgs/Detection3DArray of ``(M, 7)`` boxes with class ``names`` and ``scores``
    (1.0 each when omitted, as for ground truth). Every detection shares the array's header."""
    boxes = as_boxes(boxes)
    names = [str(n) for n in np.asarray(names, dtype=object).reshape(-1)]
    scores = np.ones(len(boxes)) if scores is None else np.asarray(scores, np.float64).reshape(-1)
    if not len(boxes) == len(names) == len(scores):
        raise RosTypesError(f"{len(boxes)} boxes, {len(names)} names, {len(scores)} scores")
    quats = yaw_to_quaternion(boxes[:, 6])
    cls = {
        n: msg_class(f"{pkg}/msg/{n}")
        for pkg, n in [
            ("geometry_msgs", "Point"),
            ("geometry_msgs", "Quaternion"),
            ("geometry_msgs", "Pose"),
            ("geometry_msgs", "PoseWithCovariance"),
            ("geometry_msgs", "Vector3"),
            ("vision_msgs", "BoundingBox3D"),
            ("vision_msgs", "ObjectHypothesis"),
            ("vision_msgs", "ObjectHypothesisWithPose"),
            ("vision_msgs", "Detection3D"),
        ]
    }
    detections = []
    for box, quat, name, score in zip(
        boxes.tolist(), quats.tolist(), names, scores.tolist(), strict=True
    ):
        pose = cls["Pose"](
            position=cls["Point"](x=box[0], y=box[1], z=box[2]),
            orientation=cls["Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
        )
        hypothesis = cls["ObjectHypothesisWithPose"](
            hypothesis=cls["ObjectHypothesis"](class_id=name, score=score),
            pose=cls["PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        )
        detections.append(
            cls["Detection3D"](
                header=header_msg(stamp_ns, frame_id, msg_class),
                results=[hypothesis],
                bbox=cls["BoundingBox3D"](
                    center=pose, size=cls["Vector3"](x=box[3], y=box[4], z=box[5])
                ),
                id="",
            )
        )
    return msg_class(DETECTION3D_ARRAY)(
        header=header_msg(stamp_ns, frame_id, msg_class), detections=detections
    )


def msg_to_boxes(msg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes ``(M, 7)`` float64, class names ``(M,)`` object and scores ``(M,)`` of a
    Detection3DArray. A detection without results gets name ``""`` and score 0."""
    boxes = np.zeros((len(msg.detections), 7))
    quats = np.zeros((len(msg.detections), 4))
    names = np.empty(len(msg.detections), dtype=object)
    scores = np.zeros(len(msg.detections))
    for i, det in enumerate(msg.detections):
        p, q, s = det.bbox.center.position, det.bbox.center.orientation, det.bbox.size
        boxes[i, :6] = (p.x, p.y, p.z, s.x, s.y, s.z)
        quats[i] = (q.x, q.y, q.z, q.w)
        names[i] = det.results[0].hypothesis.class_id if det.results else ""
        scores[i] = det.results[0].hypothesis.score if det.results else 0.0
    boxes[:, 6] = quaternion_to_yaw(quats)
    return boxes, names, scores
