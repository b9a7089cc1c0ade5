"""TF of the nodes: quaternions, chained lookups through a common ancestor, boxes moved; the
listener asks tf2 for the cloud's stamp on the node's clock, counts fallbacks and unregisters."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dadt_ros.nodes.transforms import (
    TransformError,
    TransformTree,
    quaternion_matrix,
    transform_boxes,
)


def pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    out[:3, 3] = (x, y, z)
    return out


def test_quaternion_matrix_turns_about_z_and_refuses_zero():
    np.testing.assert_allclose(
        quaternion_matrix(0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)) @ [1, 0, 0],
        [0, 1, 0],
        atol=1e-12,
    )
    np.testing.assert_allclose(quaternion_matrix(0, 0, 0, 2.0), np.eye(3))  # normalised
    with pytest.raises(TransformError):
        quaternion_matrix(0, 0, 0, 0)


def test_lookup_chains_through_the_common_ancestor():
    tree = TransformTree()
    tree.set("base_link", "lidar", pose(1.0, 0.0, 1.8, 0.0))
    tree.set("/base_link", "camera", pose(0.5, 0.2, 1.2, math.pi / 2))
    lidar_in_base = tree.lookup("base_link", "lidar")
    np.testing.assert_allclose(lidar_in_base @ [0, 0, 0, 1], [1.0, 0.0, 1.8, 1])
    np.testing.assert_allclose(
        tree.lookup("lidar", "base_link") @ [1.0, 0.0, 1.8, 1], [0, 0, 0, 1], atol=1e-12
    )
    # camera -> base_link -> lidar: a point 1 m ahead of the camera (its x is base_link's y).
    point = tree.lookup("lidar", "camera") @ [1.0, 0.0, 0.0, 1]
    np.testing.assert_allclose(point, [-0.5, 1.2, -0.6, 1], atol=1e-12)
    np.testing.assert_allclose(tree.lookup("lidar", "lidar"), np.eye(4))
    with pytest.raises(TransformError, match="no transform links"):
        tree.lookup("lidar", "map")
    tree.set("lidar", "base_link", np.eye(4))  # now base_link -> lidar -> base_link
    with pytest.raises(TransformError, match="loop"):
        tree.lookup("camera", "map")


def test_boxes_move_with_their_heading():
    boxes = np.array([[10.0, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0], [5.0, 5.0, 0.0, 1.0, 1.0, 1.0, 3.0]])
    moved = transform_boxes(boxes, pose(1.0, 2.0, 0.5, math.pi / 2))
    np.testing.assert_allclose(moved[0], [1.0, 12.0, -0.5, 4.0, 1.8, 1.5, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(moved[1, :3], [-4.0, 7.0, 0.5], atol=1e-12)
    assert moved[1, 6] == pytest.approx(3.0 + math.pi / 2 - 2 * math.pi)  # wrapped
    back = transform_boxes(moved, np.linalg.inv(pose(1.0, 2.0, 0.5, math.pi / 2)))
    np.testing.assert_allclose(back, boxes, atol=1e-12)


# ------------------------------------------------------------------ TfListener with tf2_ros


class FakeClock:
    def __init__(self, clock_type: object) -> None:
        self.clock_type = clock_type


class FakeNode:
    """What TfListener uses of a node: its clock, logger and subscriptions."""

    def __init__(self, clock_type: object) -> None:
        self.clock = FakeClock(clock_type)
        self.destroyed: list[object] = []

    def get_clock(self) -> FakeClock:
        return self.clock

    def get_logger(self) -> object:
        return None

    def create_subscription(self, *args: object) -> object:
        return ("subscription", args[1])

    def destroy_subscription(self, subscription: object) -> None:
        self.destroyed.append(subscription)


def stamped_transform(x: float) -> SimpleNamespace:
    translation = SimpleNamespace(x=x, y=0.0, z=0.0)
    rotation = SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0)
    return SimpleNamespace(transform=SimpleNamespace(translation=translation, rotation=rotation))


def fake_tf2(known_stamps: set[int]) -> tuple[SimpleNamespace, list]:
    """A tf2_ros stand-in: Buffer records how it was made and every time it was asked for; it
    knows the transform at ``known_stamps`` (x = the stamp in s) and its newest (x = -1)."""
    calls: list = []

    class Buffer:
        def __init__(self, cache_time: object = None, node: object = None) -> None:
            calls.append(("buffer", node))

        def lookup_transform(self, target, source, time, timeout=None):
            calls.append(("lookup", target, source, time, timeout))
            if time.nanoseconds == 0:
                return stamped_transform(-1.0)
            if time.nanoseconds in known_stamps:
                return stamped_transform(time.nanoseconds / 1e9)
            raise RuntimeError("Lookup would require extrapolation into the future")

    class TransformListener:
        def __init__(self, buffer: object, node: object) -> None:
            calls.append(("listener", buffer, node))

        def unregister(self) -> None:
            calls.append(("unregister",))

    return SimpleNamespace(Buffer=Buffer, TransformListener=TransformListener), calls


def test_lookups_ask_for_the_stamp_on_the_node_clock_and_count_fallbacks(monkeypatch):
    pytest.importorskip("rclpy")
    from rclpy.clock import ClockType

    from dadt_ros.nodes import transforms

    module, calls = fake_tf2({5_000_000_000})
    monkeypatch.setattr(transforms, "import_tf2", lambda: module)
    node = FakeNode(ClockType.ROS_TIME)
    listener = transforms.TfListener(node, timeout_s=0.05)
    assert calls[0] == ("buffer", node)  # made with the node: it runs on the node's clock
    assert calls[1][0] == "listener" and calls[1][2] is node

    matrix = listener.lookup("odom", "velodyne", 5_000_000_000)
    assert matrix[0, 3] == pytest.approx(5.0)  # the transform at the cloud's stamp
    _, target, source, time, timeout = calls[2]
    assert (target, source, time.nanoseconds) == ("odom", "velodyne", 5_000_000_000)
    assert time.clock_type == ClockType.ROS_TIME and timeout.nanoseconds == 50_000_000
    assert listener.fallback_counts() == {}

    matrix = listener.lookup("odom", "velodyne", 7_000_000_000)  # not known at that time
    assert matrix[0, 3] == pytest.approx(-1.0)  # the newest, counted
    assert [c[3].nanoseconds for c in calls[3:]] == [7_000_000_000, 0]
    assert listener.fallback_counts() == {"not_at_stamp": 1}

    listener.lookup("base_footprint", "velodyne")  # no stamp: the newest, not a fallback
    assert calls[-1][3].nanoseconds == 0 and listener.fallback_counts() == {"not_at_stamp": 1}

    listener.destroy()
    assert calls[-1] == ("unregister",)  # its /tf subscriptions go now
    listener.destroy()  # twice is harmless
    assert calls.count(("unregister",)) == 1


def test_without_tf2_a_stamped_lookup_through_tf_counts_as_newest(monkeypatch):
    pytest.importorskip("rclpy")
    from rclpy.clock import ClockType

    from dadt_ros.nodes import transforms

    monkeypatch.setattr(transforms, "import_tf2", lambda: None)
    node = FakeNode(ClockType.ROS_TIME)
    listener = transforms.TfListener(node)
    listener.tree.set("base_link", "velodyne", pose(1.0, 0.0, 1.8, 0.0), static=True)
    listener.tree.set("odom", "base_link", pose(10.0, 0.0, 0.0, 0.0), static=False)
    listener.lookup("base_link", "velodyne", 1)  # static only: exact at any time
    assert listener.fallback_counts() == {}
    np.testing.assert_allclose(listener.lookup("odom", "velodyne", 1)[:3, 3], [11.0, 0.0, 1.8])
    assert listener.fallback_counts() == {"no_tf2_buffer": 1}
    listener.destroy()
    assert node.destroyed == [("subscription", "/tf_static"), ("subscription", "/tf")]


def test_the_real_tf2_buffer_uses_the_node_clock_and_the_listener_unregisters():
    tf2_ros = pytest.importorskip("tf2_ros", reason="tf2_ros (tf2_ros_py) is not installed here")
    import rclpy
    from rclpy.context import Context

    from dadt_ros.nodes.transforms import TfListener

    context = Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("tf_check", context=context)
        listener = TfListener(node)
        assert listener.uses_tf2 and isinstance(listener._tf2, tf2_ros.Buffer)
        assert listener._tf2.clock is node.get_clock()
        with pytest.raises(TransformError):
            listener.lookup("odom", "velodyne", 1_000_000_000)
        before = len(node.subscriptions)
        listener.destroy()
        assert len(node.subscriptions) < before
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
