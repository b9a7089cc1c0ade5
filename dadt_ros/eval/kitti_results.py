"""KITTI result files (label_2 columns plus a score, one ``NNNNNN.txt`` per frame): writing our
detections as them, and reading those of any detector (OpenPCDet's, for instance) to score."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.kitti import (
    KittiFormatError,
    KittiLabels,
    boxes_to_kitti_camera,
    camera_to_lidar_boxes,
    read_label,
)
from dadt_ros.eval.camera_view import frame_camera
from dadt_ros.eval.image_boxes import image_boxes


def detections_to_kitti(detections: Detections, frame: LabelledFrame) -> KittiLabels:
    """A KITTI result file's rows for one frame's detections (camera-frame boxes, alpha, score).

    The 2D box is the one our evaluator derives (corners projected with P2, cut at the camera's
    near plane, clipped to the image), so an external KITTI evaluator applies the same
    2D-height rule to these files as :func:`dadt_ros.eval.predictions.evaluate_predictions` does.
    """
    calib, size = frame_camera(frame)
    labels = boxes_to_kitti_camera(
        detections.boxes, calib, detections.names, detections.scores, size
    )
    labels.bbox = image_boxes(detections.boxes, calib, size)
    return labels


def read_result_dir(pred_dir: str | Path, frames: Sequence[LabelledFrame]) -> list[Detections]:
    """The detections in ``pred_dir/<frame_id>.txt`` for each frame, as LiDAR boxes (through the
    frame's calibration). Every frame needs a file (an empty one: no detections) and every row a
    score; files of frames not asked for are not read. The file's 2D box column is not used: the
    evaluator derives its own from the 3D box, as for our own detections."""
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise KittiFormatError(f"{pred_dir}: no such directory of KITTI result files")
    missing = [f.frame_id for f in frames if not (pred_dir / f"{f.frame_id}.txt").is_file()]
    if missing:
        raise KittiFormatError(
            f"{pred_dir}: {len(missing)} of {len(frames)} frames have no result file, e.g. "
            f"{missing[0]}.txt (a detector with nothing to report writes an empty file)"
        )
    out = []
    for frame in frames:
        path = pred_dir / f"{frame.frame_id}.txt"
        labels = read_label(path)
        if labels.score is None and len(labels):
            raise KittiFormatError(
                f"{path}: no score column (16th): a result file needs one to be ranked for AP"
            )
        calib, _ = frame_camera(frame)
        scores = labels.score if labels.score is not None else np.zeros(0)
        out.append(Detections(camera_to_lidar_boxes(labels, calib), labels.names, scores))
    return out
