"""Waymo Open Dataset style LEVEL_1 3D AP and APH (heading-weighted AP).

Follows the Waymo metrics library (``waymo_open_dataset/metrics``: ``detection_metrics.cc``,
``metrics_utils.cc``, ``matcher.cc``, the default config of
``tools/compute_detection_metrics_main.cc``):

* per frame and class, predictions with ``score >= cutoff`` for each of the 101 cutoffs
  0, 0.01, .., 0.99, 1.0 are matched to ground truth by the Hungarian matcher: an optimal
  assignment maximising the summed IoU quantised to 1e-6, using only pairs with 3D IoU >= the class
  threshold (Vehicle 0.7, Pedestrian 0.5, Cyclist 0.5);
* a matched prediction is a TP (whatever its ground truth's level) with heading accuracy
  ``1 - |dyaw| / pi``, dyaw wrapped to [0, pi]; an unmatched one is an FP; an unmatched ground
  truth is an FN only if it is LEVEL_1;
* per cutoff, precision = TP / (TP + FP) (0 if none), precision_ha = sum(accuracy) / (TP + FP),
  recall = TP / (TP + FN) for both; precision is set to 1 where recall is 0;
* AP (``ComputeMeanAveragePrecision``): the best precision per recall, made max-to-the-right,
  is sampled at least every 0.05 of recall (``desired_recall_delta``), the recall-0 point takes its
  right neighbour's precision, and the area is integrated with the trapezoid rule. Reported x 100.

Our frames to Waymo's objects, documented choices:

* Ground truth with a known ``num_points`` of 0 is dropped (the metrics tool skips boxes without
  LiDAR points), so a prediction on it is an FP.
* Difficulty: ``difficulty`` 2 is LEVEL_2; -1 ("not scored") is treated as LEVEL_2 (matchable, never
  missed); 0 is "unset" (Waymo's UNKNOWN) and, like the tool, becomes LEVEL_2 when the box holds at
  most 5 points, LEVEL_1 otherwise; 1 is LEVEL_1.
* Class names match case-insensitively; ``Car`` also matches Waymo's ``Vehicle``.
* Arithmetic is float64 (the library uses float32), so values can differ in the last digits.
* A class with nothing to recall (no LEVEL_1 ground truth and no matched LEVEL_2 one, so
  TP + FN = 0 at every cutoff) gets ``None``; the library reports 0.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from dadt_ros.boxes import wrap_angle
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.eval.common import EvaluationError, align_predictions, lower_names, thresholds_for
from dadt_ros.eval.iou import iou_bev_3d_blocks

#: Waymo's 3D IoU thresholds, keyed by our class names (``Car`` is Waymo's Vehicle).
WAYMO_IOU_THRESHOLDS: dict[str, float] = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
#: Score cutoffs of the metrics tool's default config.
SCORE_CUTOFFS: np.ndarray = np.array([i * 0.01 for i in range(100)] + [1.0])
#: Recall spacing of the AP integration (``Config.desired_recall_delta`` default).
DESIRED_RECALL_DELTA = 0.05
#: Boxes with at most this many points are LEVEL_2 when no difficulty was labelled.
LEVEL2_MAX_POINTS = 5
#: IoU quantisation of the Hungarian matcher (``kMaxIoU``).
_IOU_QUANTUM = 1_000_000

_ALIASES: dict[str, tuple[str, ...]] = {"car": ("car", "vehicle")}


def heading_accuracy(yaw_a: np.ndarray, yaw_b: np.ndarray) -> np.ndarray:
    """Waymo's heading accuracy ``1 - |dyaw| / pi`` with dyaw wrapped to ``[0, pi]``."""
    diff = np.abs(wrap_angle(yaw_a) - wrap_angle(yaw_b))
    diff = np.where(diff > np.pi, 2.0 * np.pi - diff, diff)
    return np.clip(1.0 - diff / np.pi, 0.0, 1.0)


def mean_average_precision(
    precisions: np.ndarray, recalls: np.ndarray, max_recall_delta: float = DESIRED_RECALL_DELTA
) -> float:
    """Area under the max-to-the-right P/R curve, as Waymo's ``ComputeMeanAveragePrecision`` (0..1)."""
    if len(precisions) == 0:
        return 0.0
    # Seeding recall 0 with precision 1 also covers the library's "precision 1 where recall is 0".
    best: dict[float, float] = {0.0: 1.0}
    for p, r in zip(np.asarray(precisions, float), np.asarray(recalls, float), strict=True):
        best[float(r)] = max(best.get(float(r), 0.0), float(p))
    recalls_sorted = sorted(best)
    # Walk from high to low recall, inserting fill points so no recall gap exceeds the delta.
    curve: list[tuple[float, float]] = []
    last_recall = recalls_sorted[0]
    max_precision = 0.0
    for r in reversed(recalls_sorted):
        while last_recall - r > max_recall_delta + 1e-6:
            last_recall -= max_recall_delta
            curve.append((max_precision, last_recall))
        max_precision = max(best[r], max_precision)
        curve.append((max_precision, r))
        last_recall = r
    if len(curve) < 2:
        return 0.0
    curve[-1] = (curve[-2][0], curve[-1][1])
    p = np.array([c[0] for c in curve])
    r = np.array([c[1] for c in curve])
    return float(np.sum(0.5 * (r[:-1] - r[1:]) * (p[:-1] + p[1:])))


def _gt_is_level1(frame: LabelledFrame, keep: np.ndarray) -> np.ndarray:
    assert frame.difficulty is not None  # LabelledFrame fills it in
    diff = frame.difficulty[keep]
    level1 = (diff == 0) | (diff == 1)
    if frame.num_points is not None:
        points = np.asarray(frame.num_points).reshape(-1)[keep]
        level1 &= ~((diff == 0) & (points <= LEVEL2_MAX_POINTS))
    return level1


def _match(weights: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian matching on the allowed ``edges``: matched (row, col) pairs."""
    rows, cols = linear_sum_assignment(weights, maximize=True)
    ok = edges[rows, cols]
    return rows[ok], cols[ok]


def _frame_counts(
    frame: LabelledFrame,
    det: Detections,
    frame_iou: np.ndarray,
    names: tuple[str, ...],
    threshold: float,
    cutoffs: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TP, FP, FN (LEVEL_1) and summed heading accuracy per cutoff for one frame and class.

    ``frame_iou`` is the 3D IoU of all of the frame's detections with all its ground truth.
    """
    gt_keep = np.isin(lower_names(frame.names), names)
    if frame.num_points is not None:
        gt_keep &= np.asarray(frame.num_points).reshape(-1) > 0
    level1 = _gt_is_level1(frame, gt_keep)
    det_keep = np.isin(lower_names(det.names), names)
    order = np.argsort(-det.scores[det_keep], kind="stable")
    det_index = np.flatnonzero(det_keep)[order]
    boxes = det.boxes[det_index]
    scores = det.scores[det_index]
    # Compared in float32, the precision of the library's scores and cutoffs.
    included = (scores.astype(np.float32)[None, :] >= cutoffs.astype(np.float32)[:, None]).sum(1)
    n_level1 = int(level1.sum())
    zeros = np.zeros(len(cutoffs))
    if len(boxes) == 0 or not gt_keep.any():
        return zeros, included.astype(float), np.full(len(cutoffs), float(n_level1)), zeros

    gt_boxes = frame.boxes[gt_keep]
    iou = frame_iou[np.ix_(det_index, np.flatnonzero(gt_keep))]
    edges = iou >= threshold
    accuracy = heading_accuracy(boxes[:, None, 6], gt_boxes[None, :, 6])
    # Cumulative TP / accuracy / matched-LEVEL_1 counts for the top-n predictions, n = 0..P.
    n_pred = len(boxes)
    cum_tp, cum_ha, cum_l1 = (np.zeros(n_pred + 1) for _ in range(3))
    if (edges.sum(axis=1) <= 1).all() and (edges.sum(axis=0) <= 1).all():
        # No prediction competes for a ground truth: every allowed pair is in the optimum.
        has = edges.any(axis=1)
        col = np.argmax(edges, axis=1)
        cum_tp[1:] = np.cumsum(has)
        cum_ha[1:] = np.cumsum(np.where(has, accuracy[np.arange(n_pred), col], 0.0))
        cum_l1[1:] = np.cumsum(has & level1[col])
    else:
        weights = np.where(edges, np.round(iou * _IOU_QUANTUM), 0.0)
        for n in np.unique(included):
            if n == 0:
                continue
            rows, cols = _match(weights[:n], edges[:n])
            cum_tp[n] = len(rows)
            cum_ha[n] = accuracy[rows, cols].sum()
            cum_l1[n] = level1[cols].sum()
    tp = cum_tp[included]
    return tp, included - tp, n_level1 - cum_l1[included], cum_ha[included]


def evaluate_waymo(
    gt_frames: Sequence[LabelledFrame],
    predictions: Sequence[Detections] | Mapping[str, Detections],
    classes: Sequence[str] = ("Car", "Pedestrian", "Cyclist"),
    iou_thresholds: Mapping[str, float] | None = None,
    score_cutoffs: Sequence[float] | None = None,
) -> dict[str, Any]:
    """Waymo LEVEL_1 3D AP and APH per class, as a JSON-ready dict.

    Returns ``{"metric": "waymo", "frames": N, "classes": {cls: {"ap_l1": .., "aph_l1": ..}}}``
    with values in 0..100, or ``None`` for a class with nothing to recall. Scores are
    expected in [0, 1] like the library's cutoffs. See the module docstring for the rules.
    """
    thresholds = thresholds_for(classes, WAYMO_IOU_THRESHOLDS, iou_thresholds)
    cutoffs = SCORE_CUTOFFS if score_cutoffs is None else np.asarray(score_cutoffs, dtype=float)
    if cutoffs.ndim != 1 or len(cutoffs) == 0:
        raise EvaluationError(f"score_cutoffs must be a non-empty 1-D list, got {cutoffs.shape}")
    aligned = align_predictions(gt_frames, predictions)
    ious = iou_bev_3d_blocks([(d.boxes, f.boxes) for f, d in zip(gt_frames, aligned, strict=True)])

    results: dict[str, dict[str, float | None]] = {}
    for cls in classes:
        names = _ALIASES.get(cls.lower(), (cls.lower(),))
        tp, fp, fn, ha = (np.zeros(len(cutoffs)) for _ in range(4))
        for frame, det, (_, iou) in zip(gt_frames, aligned, ious, strict=True):
            counts = _frame_counts(frame, det, iou, names, thresholds[cls], cutoffs)
            for total, part in zip((tp, fp, fn, ha), counts, strict=True):
                total += part
        if not (tp + fn).any():
            results[cls] = {"ap_l1": None, "aph_l1": None}
            continue
        detected = tp + fp
        recall = np.where(tp + fn > 0, tp / np.maximum(tp + fn, 1), 0.0)
        precision = np.where(detected > 0, tp / np.maximum(detected, 1), 0.0)
        precision_ha = np.where(detected > 0, ha / np.maximum(detected, 1), 0.0)
        results[cls] = {
            "ap_l1": 100.0 * mean_average_precision(precision, recall),
            "aph_l1": 100.0 * mean_average_precision(precision_ha, recall),
        }
    return {"metric": "waymo", "frames": len(gt_frames), "classes": results}
