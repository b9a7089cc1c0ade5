"""TF for the nodes: where frames are relative to each other, and boxes moved between them.

``tf2_ros`` is used where it imports (a ROS 2 install). Without it (the PyPI wheels have no
tf2), :class:`TfListener` subscribes to ``/tf_static`` (reliable, transient local: a late
joiner still gets the latched transforms) and ``/tf`` on ``tf2_msgs/TFMessage`` and keeps the
newest transform of each child frame in a :class:`TransformTree`. That fallback does not
interpolate in time: a lookup gets the newest transforms, which is exact for static mounts
(``base_link -> lidar``) and an approximation for moving frames.

Boxes are ``(N, 7)`` ``x, y, z, l, w, h, yaw``: the centre is transformed, the yaw turned by
the transform's rotation of the heading; boxes stay upright (a mount's roll and pitch leave
them upright, as the labels are).
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from dadt_ros.boxes import wrap_angle


class TransformError(LookupError):
    """No chain of known transforms links the two frames."""


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The 3x3 rotation of a unit quaternion (normalised first)."""
    q = np.array([x, y, z, w], dtype=np.float64)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm == 0:
        raise TransformError(f"quaternion {q.tolist()} is not a rotation")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform_matrix(msg: Any) -> np.ndarray:
    """4x4 of a ``geometry_msgs/Transform``: points in the child frame to the parent frame."""
    out = np.eye(4)
    t, r = msg.translation, msg.rotation
    out[:3, :3] = quaternion_matrix(r.x, r.y, r.z, r.w)
    out[:3, 3] = (t.x, t.y, t.z)
    return out


def transform_boxes(boxes: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``boxes`` moved by the 4x4 ``matrix`` (source frame -> target frame)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ matrix[:3, :3].T + matrix[:3, 3]
    heading = np.stack([np.cos(boxes[:, 6]), np.sin(boxes[:, 6]), np.zeros(len(boxes))], axis=1)
    turned = heading @ matrix[:3, :3].T
    out[:, 6] = wrap_angle(np.arctan2(turned[:, 1], turned[:, 0]))
    return out


class TransformTree:
    """The newest transform of each child frame to its parent; :meth:`lookup` chains them.
    Thread-safe: a subscription fills it while node threads look up."""

    def __init__(self) -> None:
        self._parents: dict[str, tuple[str, np.ndarray]] = {}
        self._lock = threading.Lock()

    def set(self, parent: str, child: str, matrix: np.ndarray) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")  # tf2 ignores a leading slash
        if parent == child:
            raise TransformError(f"a transform from {child!r} to itself")
        with self._lock:
            self._parents[child] = (parent, np.asarray(matrix, dtype=np.float64))

    def _to_root(self, frame: str) -> list[tuple[str, np.ndarray]]:
        """``frame`` and each ancestor with the matrix from ``frame`` to it."""
        chain = [(frame, np.eye(4))]
        seen = {frame}
        while frame in self._parents:
            parent, matrix = self._parents[frame]
            if parent in seen:
                raise TransformError(f"the transforms of {frame!r} form a loop")
            seen.add(parent)
            chain.append((parent, matrix @ chain[-1][1]))
            frame = parent
        return chain

    def lookup(self, target: str, source: str) -> np.ndarray:
        """4x4 taking points in ``source`` to ``target`` (tf2's ``lookup_transform(target,
        source)``); :class:`TransformError` when no chain links them."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        with self._lock:
            up_from_source = self._to_root(source)
            up_from_target = dict(self._to_root(target))
        for frame, source_to_frame in up_from_source:
            if frame in up_from_target:  # the nearest common ancestor
                return np.linalg.inv(up_from_target[frame]) @ source_to_frame
        raise TransformError(f"no transform links {source!r} to {target!r}")


def _tf_static_qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    # What tf2_ros's StaticTransformBroadcaster offers, so its latched messages reach us.
    return QoSProfile(
        depth=100,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


class TfListener:
    """Lookups for ``node``: tf2_ros's buffer where installed, else the ``/tf_static`` + ``/tf``
    listener of the module docstring. :meth:`lookup` raises :class:`TransformError`."""

    def __init__(self, node: Any) -> None:
        try:
            import tf2_ros
        except ImportError:
            tf2_ros = None
        self._tf2 = None
        if tf2_ros is not None:
            self._tf2 = tf2_ros.Buffer()
            self._keep = tf2_ros.TransformListener(self._tf2, node)
            return
        from tf2_msgs.msg import TFMessage

        self.tree = TransformTree()
        self._subscriptions = [
            node.create_subscription(TFMessage, "/tf_static", self._on_tf, _tf_static_qos()),
            node.create_subscription(TFMessage, "/tf", self._on_tf, 100),
        ]
        self._node = node

    def _on_tf(self, msg: Any) -> None:
        for stamped in msg.transforms:
            try:
                self.tree.set(
                    stamped.header.frame_id,
                    stamped.child_frame_id,
                    transform_matrix(stamped.transform),
                )
            except TransformError as exc:  # a bad transform is skipped, the rest kept
                self._node.get_logger().warning(f"ignored transform: {exc}")

    def lookup(self, target: str, source: str) -> np.ndarray:
        if self._tf2 is None:
            return self.tree.lookup(target, source)
        from rclpy.time import Time

        try:
            stamped = self._tf2.lookup_transform(target, source, Time())
        except Exception as exc:  # tf2's LookupException, ConnectivityException, ...
            raise TransformError(str(exc)) from exc
        return transform_matrix(stamped.transform)

    def destroy(self) -> None:
        if self._tf2 is not None:
            self._keep = None
            return
        for subscription in self._subscriptions:
            self._node.destroy_subscription(subscription)
        self._subscriptions = []
