"""TF math of the nodes: quaternions, chained lookups through a common ancestor, boxes moved."""

from __future__ import annotations

import math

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
