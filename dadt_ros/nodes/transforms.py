"""TF for the nodes: where frames are relative to each other, and boxes moved between them.

``tf2_ros`` (from the ``tf2_ros_py`` package) is used where it imports (a ROS 2 install): its
``Buffer`` is made with the node, so it runs on the node's clock (``use_sim_time`` follows
/clock, and a jump back in time, a looping bag, clears it), and a lookup asks for the
transform at the message's stamp, waiting at most :data:`LOOKUP_TIMEOUT_S`. When that fails
(the transform at that time is not known yet, or no longer), the lookup falls back to the
newest transform and counts it (:attr:`TfListener.fallbacks`, reported in diagnostics).

Without tf2_ros (the PyPI wheels have no tf2), :class:`TfListener` subscribes to
``/tf_static`` (reliable, transient local: a late joiner still gets the latched transforms)
and ``/tf`` on ``tf2_msgs/TFMessage`` and keeps the newest transform of each child frame in a
:class:`TransformTree`. That does not interpolate in time: exact for static mounts
(``base_link -> lidar``); a lookup at a stamp through a frame from ``/tf`` gets the newest
transform and counts as a fallback.

Boxes are ``(N, 7)`` ``x, y, z, l, w, h, yaw``: the centre is transformed, the yaw turned by
the transform's rotation of the heading; boxes stay upright (a mount's roll and pitch leave
them upright, as the labels are).
"""

from __future__ import annotations

import threading
from collections import Counter
from types import ModuleType
from typing import Any

import numpy as np

from dadt_ros.boxes import wrap_angle

LOOKUP_TIMEOUT_S = 0.05  # how long a lookup at a stamp waits for TF to catch up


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
        self._parents: dict[str, tuple[str, np.ndarray, bool]] = {}
        self._lock = threading.Lock()

    def set(self, parent: str, child: str, matrix: np.ndarray, static: bool = True) -> None:
        """``child``'s transform to ``parent``; ``static`` when it came from /tf_static."""
        parent, child = parent.lstrip("/"), child.lstrip("/")  # tf2 ignores a leading slash
        if parent == child:
            raise TransformError(f"a transform from {child!r} to itself")
        with self._lock:
            self._parents[child] = (parent, np.asarray(matrix, dtype=np.float64), static)

    def _to_root(self, frame: str) -> list[tuple[str, np.ndarray, bool]]:
        """``frame`` and each ancestor with the matrix from ``frame`` to it, and whether every
        link on the way is static."""
        chain = [(frame, np.eye(4), True)]
        seen = {frame}
        while frame in self._parents:
            parent, matrix, static = self._parents[frame]
            if parent in seen:
                raise TransformError(f"the transforms of {frame!r} form a loop")
            seen.add(parent)
            chain.append((parent, matrix @ chain[-1][1], static and chain[-1][2]))
            frame = parent
        return chain

    def lookup_static(self, target: str, source: str) -> tuple[np.ndarray, bool]:
        """The 4x4 of :meth:`lookup`, and whether only static transforms made it."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4), True
        with self._lock:
            up_from_source = self._to_root(source)
            up_from_target = {frame: (m, st) for frame, m, st in self._to_root(target)}
        for frame, source_to_frame, source_static in up_from_source:
            if frame in up_from_target:  # the nearest common ancestor
                target_to_frame, target_static = up_from_target[frame]
                matrix = np.linalg.inv(target_to_frame) @ source_to_frame
                return matrix, source_static and target_static
        raise TransformError(f"no transform links {source!r} to {target!r}")

    def lookup(self, target: str, source: str) -> np.ndarray:
        """4x4 taking points in ``source`` to ``target`` (tf2's ``lookup_transform(target,
        source)``); :class:`TransformError` when no chain links them."""
        return self.lookup_static(target, source)[0]


def _tf_static_qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    # What tf2_ros's StaticTransformBroadcaster offers, so its latched messages reach us.
    return QoSProfile(
        depth=100,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def import_tf2() -> ModuleType | None:
    """The ``tf2_ros`` module, or None where it is not installed (tests replace this)."""
    try:
        import tf2_ros
    except ImportError:
        return None
    return tf2_ros


class TfListener:
    """Lookups for ``node``: tf2_ros's buffer where installed, else the ``/tf_static`` + ``/tf``
    listener of the module docstring. :meth:`lookup` raises :class:`TransformError`;
    :attr:`fallbacks` counts, by reason, lookups at a stamp that got the newest transform."""

    def __init__(self, node: Any, timeout_s: float = LOOKUP_TIMEOUT_S) -> None:
        self._node = node
        self._timeout_s = timeout_s
        self.fallbacks: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._listener: Any = None
        self._subscriptions: list[Any] = []
        tf2_ros = import_tf2()
        self._tf2: Any = None
        if tf2_ros is not None:
            # With the node: the buffer reads the node's clock (sim time, jumps back).
            self._tf2 = tf2_ros.Buffer(node=node)
            self._listener = tf2_ros.TransformListener(self._tf2, node)
            return
        from tf2_msgs.msg import TFMessage

        self.tree = TransformTree()
        self._subscriptions = [
            node.create_subscription(
                TFMessage, "/tf_static", lambda m: self._on_tf(m, True), _tf_static_qos()
            ),
            node.create_subscription(TFMessage, "/tf", lambda m: self._on_tf(m, False), 100),
        ]

    @property
    def uses_tf2(self) -> bool:
        return self._tf2 is not None

    def _on_tf(self, msg: Any, static: bool) -> None:
        for stamped in msg.transforms:
            try:
                self.tree.set(
                    stamped.header.frame_id,
                    stamped.child_frame_id,
                    transform_matrix(stamped.transform),
                    static,
                )
            except TransformError as exc:  # a bad transform is skipped, the rest kept
                self._node.get_logger().warning(f"ignored transform: {exc}")

    def _fell_back(self, reason: str) -> None:
        with self._lock:
            self.fallbacks[reason] += 1

    def fallback_counts(self) -> dict[str, int]:
        with self._lock:
            return dict(sorted(self.fallbacks.items()))

    def lookup(self, target: str, source: str, stamp_ns: int | None = None) -> np.ndarray:
        """4x4 taking points in ``source`` to ``target`` at ``stamp_ns`` (None: the newest, for
        static mounts); a lookup at a stamp that has to use the newest transform is counted."""
        if self._tf2 is None:
            matrix, static = self.tree.lookup_static(target, source)
            if stamp_ns is not None and not static:
                self._fell_back("no_tf2_buffer")  # the tree keeps only the newest of /tf
            return matrix
        from rclpy.duration import Duration
        from rclpy.time import Time

        latest = Time(clock_type=self._node.get_clock().clock_type)
        if stamp_ns is not None:
            at = Time(nanoseconds=stamp_ns, clock_type=latest.clock_type)
            try:
                stamped = self._tf2.lookup_transform(
                    target, source, at, timeout=Duration(nanoseconds=int(self._timeout_s * 1e9))
                )
                return transform_matrix(stamped.transform)
            except Exception:  # tf2's Extrapolation/Lookup/Connectivity exceptions
                pass  # not known at that time (yet, or any more): the newest, counted below
        try:
            stamped = self._tf2.lookup_transform(target, source, latest)
        except Exception as exc:  # tf2's LookupException, ConnectivityException, ...
            raise TransformError(str(exc)) from exc
        if stamp_ns is not None:
            self._fell_back("not_at_stamp")
        return transform_matrix(stamped.transform)

    def destroy(self) -> None:
        """Stop listening: the /tf subscriptions go now, not when the collector runs."""
        if self._listener is not None:
            self._listener.unregister()
            self._listener = None
        for subscription in self._subscriptions:
            self._node.destroy_subscription(subscription)
        self._subscriptions = []
