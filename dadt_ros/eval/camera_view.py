"""Camera field of view: which points the model sees and which boxes count (``fov_only``).

KITTI labels only objects seen by camera 2, so a LiDAR detector scored on KITTI gets only the
points in that view, and both its detections and the ground truth are kept only where they are
*in view*: the box's projected 2D image box overlaps the image (:func:`in_camera_view`). That
test, not "centre inside the image", is used because KITTI labels objects cut by the image
border, whose centre may lie outside it; it is also what the devkit's 2D-height rule sees. On
real KITTI every label passes it; simulated roots label all objects around the sensor, and the
ground-truth side drops those out of view.
"""

from __future__ import annotations

import numpy as np

from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.kitti import DEFAULT_IMAGE_SIZE, KittiCalib, fov_mask
from dadt_ros.eval.image_boxes import image_boxes


def frame_camera(frame: LabelledFrame) -> tuple[KittiCalib, tuple[int, int]]:
    """The frame's KITTI calibration and image size; :class:`ValueError` without a calib."""
    calib = frame.meta.get("calib")
    if calib is None:
        raise ValueError(
            f"frame {frame.frame_id} has no camera calibration: the camera field of view and "
            "KITTI result files need a KITTI calib"
        )
    width, height = frame.meta.get("image_size") or DEFAULT_IMAGE_SIZE
    return calib, (int(width), int(height))


def prepare_points(
    points: np.ndarray,
    *,
    fov_only: bool,
    calib: KittiCalib | None,
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
) -> np.ndarray:
    """The points given to the model: only those in camera 2's view when ``fov_only`` (range
    cropping and everything else is the model's job)."""
    if not fov_only:
        return points
    if calib is None:
        raise ValueError("fov_only needs a camera calibration")
    return points[fov_mask(points, calib, image_size)]


def in_camera_view(
    boxes: np.ndarray, calib: KittiCalib, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE
) -> np.ndarray:
    """Boolean ``(M,)``: the box's projected 2D box overlaps the image with a positive area."""
    rect = image_boxes(boxes, calib, image_size)
    return (rect[:, 2] > rect[:, 0]) & (rect[:, 3] > rect[:, 1])


def detections_in_view(
    detections: Detections, calib: KittiCalib, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE
) -> Detections:
    """The detections whose box is in camera 2's view (:func:`in_camera_view`)."""
    if not len(detections):
        return detections
    keep = in_camera_view(detections.boxes, calib, image_size)
    return Detections(detections.boxes[keep], detections.names[keep], detections.scores[keep])


def _select_gt(frame: LabelledFrame, keep: np.ndarray) -> LabelledFrame:
    """:meth:`LabelledFrame.select` that also keeps the per-label KITTI meta arrays aligned."""
    out = frame.select(keep)
    for key in ("bbox2d", "alpha"):
        value = frame.meta.get(key)
        if value is not None and len(value) == len(keep):
            out.meta[key] = np.asarray(value)[keep]
    return out


def restrict_to_camera_view(frame: LabelledFrame) -> LabelledFrame:
    """Ground truth in camera 2's view (DontCare kept: it only acts in image space)."""
    calib, image_size = frame_camera(frame)
    keep = in_camera_view(frame.boxes, calib, image_size)
    keep |= np.array([str(n).lower() == "dontcare" for n in frame.names], dtype=bool)
    return frame if keep.all() else _select_gt(frame, keep)
