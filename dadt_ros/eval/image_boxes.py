"""2D image boxes of LiDAR-frame 3D boxes, for KITTI's image-based evaluation rules.

KITTI result files carry a 2D box per detection; our detector has none, so it is derived the way
OpenPCDet does for KITTI predictions (boxes3d_kitti_camera_to_imageboxes): the 8 corners projected
with ``P2 · R0_rect · Tr_velo_to_cam`` (KITTI object devkit readme, calibration section), min/max,
clipped to the image. Unlike a plain projection, edges crossing the camera plane are cut at a near
plane first, so boxes partly behind the camera get the box of their visible part, and a box not
visible at all (behind the camera or outside the image) gets a zero-height box.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from dadt_ros.boxes import as_boxes, corners_3d

# Depth (m) of the plane that edges are cut at before the perspective division.
NEAR_PLANE = 0.1

# Corner pairs forming the 12 box edges (corners_3d order: bottom ring, then top ring).
_EDGES = np.array(
    [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
)


class CameraCalib(Protocol):
    """Anything with KITTI's calibration matrices (e.g. ``dadt_ros.data.kitti.KittiCalib``)."""

    @property
    def P2(self) -> np.ndarray:
        """The left colour camera's 3 x 4 projection matrix."""
        ...

    @property
    def R0_rect(self) -> np.ndarray:
        """The 3 x 3 rectifying rotation of the reference camera."""
        ...

    @property
    def Tr_velo_to_cam(self) -> np.ndarray:
        """The 3 x 4 transform from LiDAR to reference camera coordinates."""
        ...


def lidar_to_image_matrix(calib: CameraCalib) -> np.ndarray:
    """The ``(3, 4)`` matrix taking homogeneous LiDAR points to homogeneous image points."""
    p2 = np.asarray(calib.P2, dtype=np.float64).reshape(3, 4)
    r0 = np.eye(4)
    r0[:3, :3] = np.asarray(calib.R0_rect, dtype=np.float64).reshape(3, 3)
    tr = np.eye(4)
    tr[:3, :] = np.asarray(calib.Tr_velo_to_cam, dtype=np.float64).reshape(3, 4)
    return p2 @ r0 @ tr


def image_boxes(
    boxes: np.ndarray, calib: CameraCalib, image_size: tuple[int, int] | None = None
) -> np.ndarray:
    """``(M, 4)`` image boxes ``(x1, y1, x2, y2)`` in pixels of LiDAR-frame boxes.

    ``image_size`` is ``(width, height)``; without it boxes are not clipped. Invisible boxes come
    back as all zeros.
    """
    b = as_boxes(boxes)
    out = np.zeros((len(b), 4))
    if len(b) == 0:
        return out
    corners = corners_3d(b)  # (M, 8, 3)
    homog = np.concatenate([corners, np.ones((*corners.shape[:2], 1))], axis=-1)
    image = homog @ lidar_to_image_matrix(calib).T  # (M, 8, 3): (u*w, v*w, w)

    start, end = image[:, _EDGES[:, 0]], image[:, _EDGES[:, 1]]  # (M, 12, 3)
    w0, w1 = start[..., 2], end[..., 2]
    # Points kept: corners in front of the near plane and where edges pierce it.
    crosses = (w0 >= NEAR_PLANE) != (w1 >= NEAR_PLANE)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(crosses, (NEAR_PLANE - w0) / np.where(crosses, w1 - w0, 1.0), 0.0)
    pierce = start + s[..., None] * (end - start)
    points = np.concatenate([image, pierce], axis=1)  # (M, 20, 3)
    valid = np.concatenate([image[..., 2] >= NEAR_PLANE, crosses], axis=1)

    depth = np.where(valid, points[..., 2], 1.0)
    u = points[..., 0] / depth
    v = points[..., 1] / depth
    visible = valid.any(axis=1)
    x1 = np.where(valid, u, np.inf).min(axis=1)
    x2 = np.where(valid, u, -np.inf).max(axis=1)
    y1 = np.where(valid, v, np.inf).min(axis=1)
    y2 = np.where(valid, v, -np.inf).max(axis=1)
    if image_size is not None:
        width, height = float(image_size[0]), float(image_size[1])
        # Outside the image means not visible; otherwise clip as OpenPCDet does (to w-1, h-1).
        visible &= (x2 > 0) & (x1 < width - 1) & (y2 > 0) & (y1 < height - 1)
        x1, x2 = np.clip(x1, 0, width - 1), np.clip(x2, 0, width - 1)
        y1, y2 = np.clip(y1, 0, height - 1), np.clip(y2, 0, height - 1)
    out[visible] = np.stack([x1, y1, x2, y2], axis=1)[visible]
    return out
