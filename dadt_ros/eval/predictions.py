"""Scoring detections against labelled frames, whoever produced them: KITTI AP R40 or Waymo
LEVEL_1 AP/APH, and the ceiling the ground truth itself reaches.

The R40 ceiling (:func:`gt_oracle_ceiling`): the KITTI devkit caps AP R40 at ``(N - 1) / 40``
for ``N <= 40`` scored ground truths (see :mod:`dadt_ros.eval.kitti_ap`), so results on small
splits are reported next to the AP of the ground truth itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.eval.camera_view import restrict_to_camera_view
from dadt_ros.eval.common import EvaluationError
from dadt_ros.eval.kitti_ap import evaluate_kitti
from dadt_ros.eval.waymo_ap import evaluate_waymo

METRICS: tuple[str, ...] = ("kitti", "waymo")


def check_metric(metric: str) -> None:
    """:class:`EvaluationError` unless ``metric`` is one of :data:`METRICS`."""
    if metric not in METRICS:
        raise EvaluationError(f"unknown metric {metric!r}; choose from {list(METRICS)}")


def evaluate_predictions(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    metric: str = "kitti",
    classes: Sequence[str] = CLASS_NAMES,
    *,
    fov_only: bool = False,
) -> dict[str, Any]:
    """KITTI AP R40 (3D and BEV) or Waymo LEVEL_1 AP/APH of ``detections`` on ``frames``.

    With ``fov_only`` only ground truth in camera 2's view is scored (detections are expected
    to be restricted already, as :func:`dadt_ros.eval.runner.predict_frames` does).
    """
    check_metric(metric)
    if fov_only:
        frames = [restrict_to_camera_view(f) for f in frames]
    if metric == "kitti":
        return evaluate_kitti(frames, detections, classes=classes)
    return evaluate_waymo(frames, detections, classes=classes)


def oracle_detections(frame: LabelledFrame, metric: str = "kitti") -> Detections:
    """The frame's own ground truth as detections of score 1: every box the metric scores
    (not DontCare or boxes without a 3D extent; for Waymo not boxes without points either)."""
    check_metric(metric)
    keep = np.array([str(n).lower() != "dontcare" for n in frame.names], dtype=bool)
    keep &= frame.boxes[:, 3:6].min(axis=1) > 0
    if metric == "waymo" and frame.num_points is not None:
        keep &= np.asarray(frame.num_points).reshape(-1) > 0
    return Detections(frame.boxes[keep], frame.names[keep], np.ones(int(keep.sum())))


def gt_oracle_ceiling(
    frames: Sequence[LabelledFrame],
    metric: str = "kitti",
    classes: Sequence[str] = CLASS_NAMES,
    *,
    fov_only: bool = False,
) -> dict[str, Any]:
    """AP of the ground truth itself, per class, same structure as the ``"classes"`` entry of
    :func:`evaluate_predictions`: what a perfect detector scores on these frames."""
    if fov_only:
        frames = [restrict_to_camera_view(f) for f in frames]
    oracle = [oracle_detections(f, metric) for f in frames]
    result: dict[str, Any] = evaluate_predictions(frames, oracle, metric, classes)["classes"]
    return result
