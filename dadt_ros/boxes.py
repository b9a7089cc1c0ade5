"""The one box convention of dadt_ros.

A box is a row ``(x, y, z, dx, dy, dz, yaw)`` in the LiDAR frame with REP-103 axes
(x forward, y left, z up): ``(x, y, z)`` is the box *centre* (not the bottom, unlike KITTI's camera
labels), ``dx`` is the length along the heading, ``dy`` the width, ``dz`` the height, and ``yaw``
is the heading about +z, counter-clockwise from +x, in radians. Other conventions (KITTI camera
labels, Waymo protos, ROS messages) are converted at the edges.
"""

from __future__ import annotations

import numpy as np

#: Classes the detector predicts, in head order.
CLASS_NAMES: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")

BOX_DIM = 7


def as_boxes(boxes: np.ndarray) -> np.ndarray:
    """Return ``boxes`` as a float64 ``(M, 7)`` array, raising ``ValueError`` on another shape."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, BOX_DIM)
    if arr.ndim != 2 or arr.shape[1] != BOX_DIM:
        raise ValueError(f"boxes must have shape (M, 7), got {arr.shape}")
    return arr


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """Bird's-eye-view corners, ``(M, 4, 2)``, counter-clockwise from front-left."""
    b = as_boxes(boxes)
    cos, sin = np.cos(b[:, 6]), np.sin(b[:, 6])
    half_l, half_w = b[:, 3] / 2.0, b[:, 4] / 2.0
    local = np.stack(
        [
            np.stack([half_l, half_w], -1),
            np.stack([-half_l, half_w], -1),
            np.stack([-half_l, -half_w], -1),
            np.stack([half_l, -half_w], -1),
        ],
        axis=1,
    )
    rot = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], axis=1)  # (M, 2, 2)
    return np.einsum("mij,mkj->mki", rot, local) + b[:, None, :2]


def corners_3d(boxes: np.ndarray) -> np.ndarray:
    """Eight corners per box, ``(M, 8, 3)``: the four BEV corners at the bottom, then the top."""
    b = as_boxes(boxes)
    bev = bev_corners(b)
    bottom = (b[:, 2] - b[:, 5] / 2.0)[:, None, None] * np.ones((1, 4, 1))
    top = bottom + b[:, 5][:, None, None]
    return np.concatenate(
        [np.concatenate([bev, bottom], -1), np.concatenate([bev, top], -1)], axis=1
    )


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Boolean ``(N, M)`` mask: point ``n`` lies inside box ``m`` (faces included)."""
    b = as_boxes(boxes)
    p = np.asarray(points, dtype=np.float64)[:, :3]
    if len(b) == 0 or len(p) == 0:
        return np.zeros((len(p), len(b)), dtype=bool)
    d = p[:, None, :] - b[None, :, :3]
    cos, sin = np.cos(b[:, 6]), np.sin(b[:, 6])
    local_x = d[..., 0] * cos + d[..., 1] * sin
    local_y = -d[..., 0] * sin + d[..., 1] * cos
    return (
        (np.abs(local_x) <= b[:, 3] / 2.0)
        & (np.abs(local_y) <= b[:, 4] / 2.0)
        & (np.abs(d[..., 2]) <= b[:, 5] / 2.0)
    )


def count_points_in_boxes(
    points: np.ndarray, boxes: np.ndarray, chunk: int = 200_000
) -> np.ndarray:
    """Points inside each box, ``(M,)`` int64, chunked so big clouds stay small in memory."""
    b = as_boxes(boxes)
    counts = np.zeros(len(b), dtype=np.int64)
    for start in range(0, len(points), chunk):
        counts += points_in_boxes(points[start : start + chunk], b).sum(0)
    return counts
