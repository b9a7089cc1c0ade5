"""KITTI 3D / BEV average precision at 40 recall positions (AP R40), vectorised.

This follows the official KITTI object devkit (``cpp/evaluate_object.cpp``: ``cleanData``,
``computeStatistics``, ``getThresholds``, ``eval_class``) and its Python port in OpenPCDet
(``kitti_object_eval_python/eval.py``: ``clean_data``, ``compute_statistic_jit``,
``get_thresholds``, ``get_mAP_R40``), step for step:

* ignore rules per class and difficulty: ground truth of the class and of the current difficulty
  (cumulative: Moderate includes Easy, Hard includes both) is scored; ground truth of a
  neighbouring class (``Van`` for ``Car``, ``Person_sitting`` for ``Pedestrian``) or of the class
  but a harder level is *ignored*: a detection may be matched to it and then counts neither as TP
  nor FP, and missing it is no FN. Detections whose 2D box is lower than 40 / 25 / 25 px are
  ignored the same way (for every class name, as the devkit does);
* score thresholds: every scored ground truth takes the highest-scoring free detection with IoU
  above the class threshold (0.7 Car, 0.5 Pedestrian / Cyclist); their scores, sorted, are sampled
  at 41 evenly spaced recalls (``getThresholds``);
* at each threshold the assignment is redone with detections below it dropped, each ground truth
  taking the free detection of largest IoU (a height-ignored one only when no other overlaps);
* precision is made non-increasing (max to the right), and AP R40 is the mean of the 40 samples at
  recall 1/40 .. 1 (recall 0 skipped), times 100.

Where our frames differ from the devkit's text files (documented choices):

* Ground-truth difficulty is the frame's ``difficulty`` (0/1/2, -1 = never scored); a KITTI reader
  must derive it from the label's 2D height, occlusion and truncation as the devkit does.
* A detection's 2D box is its 3D box projected with ``meta["calib"]`` (see :mod:`image_boxes`);
  frames without a calib (simulated, Waymo, nuScenes) skip the 2D-height rule.
* DontCare: in both devkits DontCare only acts on the 2D image metric (the C++ devkit tests it with
  the metric's own overlap, and DontCare labels' 3D boxes sit at -1000 m; the Python port checks
  ``metric == 0``), so for 3D and BEV it changes nothing and is off by default. With
  ``dontcare_2d=True`` an otherwise-false-positive detection is ignored when its 2D box lies in a
  DontCare box (``meta["bbox2d"]``) by more than the class IoU threshold of its own area, the
  devkit's 2D rule.
* A class with no scored ground truth at a level gets ``None`` there (the devkit divides by zero).

Small sets: the devkit stores precision per kept threshold, not per recall, so with N <= 40 scored
ground truths even perfect detections score (N - 1) / 40 * 100 (N thresholds, slot 0 unused by
R40). Kept as is for comparability with published numbers; mind it on ~100-frame test splits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dadt_ros.data.frame import DIFFICULTIES, Detections, LabelledFrame
from dadt_ros.eval.common import EvaluationError, align_predictions, lower_names, thresholds_for
from dadt_ros.eval.image_boxes import image_boxes
from dadt_ros.eval.iou import iou_bev_3d_blocks
from dadt_ros.eval.kitti_matching import (
    N_SAMPLE_PTS,
    ap_r40,
    counts_at_thresholds,
    score_thresholds,
    tp_scores,
)

#: IoU thresholds of the KITTI 3D benchmark (devkit ``MIN_OVERLAP``).
KITTI_IOU_THRESHOLDS: dict[str, float] = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
#: Minimum 2D box height in px per difficulty (devkit ``MIN_HEIGHT``).
MIN_HEIGHT: tuple[float, ...] = (40.0, 25.0, 25.0)
#: Ground-truth classes ignored (not missed) when evaluating a class (devkit ``cleanData``).
NEIGHBOUR_CLASS: dict[str, str] = {"car": "van", "pedestrian": "person_sitting"}

#: Supported overlap metrics (devkit ``BOX3D`` and ``GROUND``).
METRICS: tuple[str, ...] = ("3d", "bev")


@dataclass
class _Frame:
    """One frame's ground truth and detections, reduced to what the statistics need."""

    gt_names: np.ndarray  # lower-case, DontCare removed
    gt_difficulty: np.ndarray
    det_names: np.ndarray
    det_scores: np.ndarray
    det_height: np.ndarray  # 2D box height in px, inf without a calib
    det_in_dontcare: np.ndarray  # largest share of the det's 2D box inside one DontCare box
    overlaps: dict[str, np.ndarray]  # metric -> (D, G)


def _dontcare_share(det_boxes: np.ndarray, dc_boxes: np.ndarray) -> np.ndarray:
    """Per detection, max over DontCare boxes of intersection / detection area (devkit criterion 0)."""
    if len(det_boxes) == 0 or len(dc_boxes) == 0:
        return np.zeros(len(det_boxes))
    w = np.minimum(det_boxes[:, None, 2], dc_boxes[None, :, 2]) - np.maximum(
        det_boxes[:, None, 0], dc_boxes[None, :, 0]
    )
    h = np.minimum(det_boxes[:, None, 3], dc_boxes[None, :, 3]) - np.maximum(
        det_boxes[:, None, 1], dc_boxes[None, :, 1]
    )
    inter = np.where((w > 0) & (h > 0), w * h, 0.0)
    area = (det_boxes[:, 2] - det_boxes[:, 0]) * (det_boxes[:, 3] - det_boxes[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(
            area[:, None] > 0, inter / np.where(area[:, None] > 0, area[:, None], 1), 0
        )
    return share.max(axis=1)


def _scored_gt(frame: LabelledFrame) -> np.ndarray:
    """Ground truth that takes part in matching: all but DontCare (whose 3D box is a dummy)."""
    return lower_names(frame.names) != "dontcare"


def _prepare_frame(
    frame: LabelledFrame, det: Detections, overlaps: dict[str, np.ndarray]
) -> _Frame:
    names = lower_names(frame.names)
    keep = _scored_gt(frame)
    calib = frame.meta.get("calib")
    det_height = np.full(len(det), np.inf)
    det_in_dontcare = np.zeros(len(det))
    if calib is not None:
        boxes_2d = image_boxes(det.boxes, calib, frame.meta.get("image_size"))
        det_height = np.abs(boxes_2d[:, 3] - boxes_2d[:, 1])
        bbox2d = frame.meta.get("bbox2d")
        if bbox2d is not None and (~keep).any():
            bbox2d = np.asarray(bbox2d, dtype=np.float64).reshape(-1, 4)
            if len(bbox2d) != len(names):
                raise EvaluationError(
                    f"frame {frame.frame_id}: meta['bbox2d'] has {len(bbox2d)} rows for "
                    f"{len(names)} boxes"
                )
            det_in_dontcare = _dontcare_share(boxes_2d, bbox2d[~keep])
    assert frame.difficulty is not None  # LabelledFrame fills it in
    return _Frame(
        gt_names=names[keep],
        gt_difficulty=frame.difficulty[keep],
        det_names=lower_names(det.names),
        det_scores=det.scores,
        det_height=det_height,
        det_in_dontcare=det_in_dontcare,
        overlaps=overlaps,
    )


@dataclass
class _ClassBatch:
    """One class's ground truth and detections over all frames, padded to common sizes."""

    gt_kind: np.ndarray  # (F, G): 1 class, 0 neighbour class, -1 padding
    gt_difficulty: np.ndarray  # (F, G)
    det_kind: np.ndarray  # (F, D): 1 class, 0 other class, -1 padding
    det_height: np.ndarray  # (F, D)
    det_in_dontcare: np.ndarray  # (F, D)
    scores: np.ndarray  # (F, D)
    overlaps: dict[str, np.ndarray]  # metric -> (F, D, G)


def _class_batch(frames: Sequence[_Frame], cls: str, metrics: Sequence[str]) -> _ClassBatch:
    cls = cls.lower()
    neighbour = NEIGHBOUR_CLASS.get(cls)
    gt_sel = [(f.gt_names == cls) | (f.gt_names == neighbour) for f in frames]
    # Other classes' detections only matter while some level could call them height-ignored.
    det_sel = [(f.det_names == cls) | (f.det_height < max(MIN_HEIGHT)) for f in frames]
    n_gt = max([int(s.sum()) for s in gt_sel] + [0])
    # At least one (padding) detection column keeps the argmax-based assignment well defined.
    n_det = max([int(s.sum()) for s in det_sel] + [1])
    n_frames = len(frames)
    batch = _ClassBatch(
        gt_kind=np.full((n_frames, n_gt), -1, dtype=np.int8),
        gt_difficulty=np.full((n_frames, n_gt), -1, dtype=np.int64),
        det_kind=np.full((n_frames, n_det), -1, dtype=np.int8),
        det_height=np.zeros((n_frames, n_det)),
        det_in_dontcare=np.zeros((n_frames, n_det)),
        scores=np.zeros((n_frames, n_det)),
        overlaps={m: np.zeros((n_frames, n_det, n_gt)) for m in metrics},
    )
    for i, (f, gs, ds) in enumerate(zip(frames, gt_sel, det_sel, strict=True)):
        g, d = int(gs.sum()), int(ds.sum())
        batch.gt_kind[i, :g] = np.where(f.gt_names[gs] == cls, 1, 0)
        batch.gt_difficulty[i, :g] = f.gt_difficulty[gs]
        batch.det_kind[i, :d] = np.where(f.det_names[ds] == cls, 1, 0)
        batch.det_height[i, :d] = f.det_height[ds]
        batch.det_in_dontcare[i, :d] = f.det_in_dontcare[ds]
        batch.scores[i, :d] = f.det_scores[ds]
        for m in metrics:
            batch.overlaps[m][i, :d, :g] = f.overlaps[m][np.ix_(ds, gs)]
    return batch


def _ignore_flags(batch: _ClassBatch, level: int) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's ``ignored_gt`` / ``ignored_det`` (0 scored, 1 ignored, -1 not involved)."""
    diff = batch.gt_difficulty
    scored = (batch.gt_kind == 1) & (diff >= 0) & (diff <= level)
    ignored_gt = np.where(batch.gt_kind == -1, -1, np.where(scored, 0, 1)).astype(np.int8)
    too_small = batch.det_height < MIN_HEIGHT[level]
    ignored_det = np.where(
        batch.det_kind == -1, -1, np.where(too_small, 1, np.where(batch.det_kind == 1, 0, -1))
    ).astype(np.int8)
    return ignored_gt, ignored_det


def evaluate_kitti(
    gt_frames: Sequence[LabelledFrame],
    predictions: Sequence[Detections] | Mapping[str, Detections],
    classes: Sequence[str] = ("Car", "Pedestrian", "Cyclist"),
    metrics: Sequence[str] = ("3d", "bev"),
    iou_thresholds: Mapping[str, float] | None = None,
    dontcare_2d: bool = False,
) -> dict[str, Any]:
    """KITTI AP R40 per class, metric and difficulty, as a JSON-ready dict.

    Returns ``{"metric": "kitti", "frames": N, "classes": {cls: {"3d_r40": {"easy": ..,
    "moderate": .., "hard": ..}, "bev_r40": {...}}}}`` with values in 0..100 or ``None`` where the
    class has no scored ground truth at that level. See the module docstring for the rules.
    """
    metrics = tuple(metrics)
    unknown = [m for m in metrics if m not in METRICS]
    if unknown or not metrics:
        raise EvaluationError(
            f"unknown metric(s) {unknown or metrics}; choose from {list(METRICS)}"
        )
    min_overlaps = thresholds_for(classes, KITTI_IOU_THRESHOLDS, iou_thresholds)
    aligned = align_predictions(gt_frames, predictions)
    ious = iou_bev_3d_blocks(
        [(d.boxes, f.boxes[_scored_gt(f)]) for f, d in zip(gt_frames, aligned, strict=True)]
    )
    frames = [
        _prepare_frame(f, d, {"bev": bev, "3d": iou3d})
        for f, d, (bev, iou3d) in zip(gt_frames, aligned, ious, strict=True)
    ]

    results: dict[str, dict[str, Any]] = {}
    for cls in classes:
        batch = _class_batch(frames, cls, metrics)
        results[cls] = {
            f"{m}_r40": _evaluate_class_metric(batch, m, min_overlaps[cls], dontcare_2d)
            for m in metrics
        }
    return {"metric": "kitti", "frames": len(gt_frames), "classes": results}


def _evaluate_class_metric(
    batch: _ClassBatch, metric: str, min_overlap: float, dontcare_2d: bool
) -> dict[str, float | None]:
    """AP R40 at the three levels; the levels are stacked into one batch of rows."""
    n_frames = batch.scores.shape[0]
    n_levels = len(DIFFICULTIES)
    flags = [_ignore_flags(batch, level) for level in range(n_levels)]
    ignored_gt = np.concatenate([f[0] for f in flags])
    ignored_det = np.concatenate([f[1] for f in flags])
    overlaps = np.tile(batch.overlaps[metric], (n_levels, 1, 1))
    scores = np.tile(batch.scores, (n_levels, 1))
    in_dontcare = np.tile(batch.det_in_dontcare > min_overlap, (n_levels, 1)) & dontcare_2d

    matched = tp_scores(overlaps, ignored_gt, ignored_det, scores, min_overlap)
    thresholds = np.full((n_levels, N_SAMPLE_PTS), np.inf)
    n_gts, n_thresholds = [], []
    for level in range(n_levels):
        rows = slice(level * n_frames, (level + 1) * n_frames)
        n_gt = int((ignored_gt[rows] == 0).sum())
        level_scores = matched[rows][~np.isnan(matched[rows])]
        kept = score_thresholds(level_scores, n_gt)[:N_SAMPLE_PTS] if n_gt else np.zeros(0)
        thresholds[level, : len(kept)] = kept
        n_gts.append(n_gt)
        n_thresholds.append(len(kept))
    row_thresholds = np.repeat(thresholds, n_frames, axis=0)
    tp, fp, _ = counts_at_thresholds(
        overlaps, ignored_gt, ignored_det, scores, in_dontcare, min_overlap, row_thresholds
    )
    out: dict[str, float | None] = {}
    for level, name in enumerate(DIFFICULTIES):
        rows = slice(level * n_frames, (level + 1) * n_frames)
        if n_gts[level] == 0:
            out[name] = None
            continue
        out[name] = ap_r40(tp[rows].sum(axis=0), fp[rows].sum(axis=0), n_thresholds[level])
    return out
