"""The predict-and-score loop: run a detector over labelled frames and score its detections
(the core of ``dadt detect`` / ``dadt eval``, the tuner's validation and the experiments)."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, Protocol

import numpy as np

from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.kitti import DEFAULT_IMAGE_SIZE, KittiCalib
from dadt_ros.data.loading import labels_only
from dadt_ros.eval.camera_view import detections_in_view, frame_camera, prepare_points
from dadt_ros.eval.common import EvaluationError
from dadt_ros.eval.predictions import check_metric, evaluate_predictions, gt_oracle_ceiling


class PointDetector(Protocol):
    """What is needed of a model: :meth:`dadt_ros.models.Detector.predict`. The clouds are
    numpy arrays; ``list[Any]`` because a model may take torch tensors too, and a list's item
    type must match exactly."""

    def predict(
        self, points_list: list[Any], score_threshold: float | None = None
    ) -> list[Detections]:
        """Detections per cloud, those scoring under ``score_threshold`` dropped."""
        ...


def iter_predictions(
    model: PointDetector,
    frames: Iterable[LabelledFrame],
    *,
    score_threshold: float | None = None,
    fov_only: bool = False,
    batch_size: int = 1,
    progress: bool = True,
) -> Iterator[tuple[LabelledFrame, Detections]]:
    """``(frame, detections)`` per frame, in order, predicting ``batch_size`` frames at a time.

    With ``fov_only`` the model sees only the points in camera 2's view and detections out of
    that view are dropped (see :mod:`dadt_ros.eval.camera_view`).
    """
    import torch
    from tqdm import tqdm

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    total = len(frames) if isinstance(frames, Sequence) else None
    bar = tqdm(total=total, unit="frame", desc="detect", disable=not progress)
    iterator = iter(frames)
    no_camera: tuple[KittiCalib | None, tuple[int, int]] = (None, DEFAULT_IMAGE_SIZE)
    try:
        while batch := list(itertools.islice(iterator, batch_size)):
            cameras = [frame_camera(f) if fov_only else no_camera for f in batch]
            points = [
                prepare_points(f.points, fov_only=fov_only, calib=calib, image_size=size)
                for f, (calib, size) in zip(batch, cameras, strict=True)
            ]
            with torch.no_grad():
                detections = model.predict(points, score_threshold)
            if len(detections) != len(batch):
                raise RuntimeError(
                    f"model returned {len(detections)} results for {len(batch)} clouds"
                )
            for frame, det, (calib, size) in zip(batch, detections, cameras, strict=True):
                if fov_only and calib is not None:
                    det = detections_in_view(det, calib, size)
                yield frame, det
            bar.update(len(batch))
    finally:
        bar.close()


def predict_frames(
    model: PointDetector,
    frames: Iterable[LabelledFrame],
    *,
    score_threshold: float | None = None,
    fov_only: bool = False,
    batch_size: int = 1,
    progress: bool = True,
) -> list[Detections]:
    """Detections per frame (see :func:`iter_predictions`)."""
    return [
        det
        for _, det in iter_predictions(
            model,
            frames,
            score_threshold=score_threshold,
            fov_only=fov_only,
            batch_size=batch_size,
            progress=progress,
        )
    ]


def predict_labels_only(
    model: PointDetector,
    frames: Iterable[LabelledFrame],
    *,
    fov_only: bool = False,
    **predict: Any,
) -> tuple[list[LabelledFrame], list[Detections], float]:
    """``(frames without their points, detections, inference seconds)``: what scoring needs,
    without holding every scan of a long evaluation."""
    gt_frames, detections = [], []
    start = time.perf_counter()
    for frame, det in iter_predictions(model, frames, fov_only=fov_only, **predict):
        gt_frames.append(labels_only(frame))
        detections.append(det)
    return gt_frames, detections, time.perf_counter() - start


def score_predictions(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    metric: str = "kitti",
    classes: Sequence[str] = CLASS_NAMES,
    *,
    fov_only: bool = False,
) -> dict[str, Any]:
    """:func:`evaluate_predictions`'s dict plus ``"ceiling"`` (:func:`gt_oracle_ceiling`) and
    ``"fov_only"``: the scores ``dadt eval`` reports, whoever made the detections."""
    check_metric(metric)
    if not frames:
        raise EvaluationError("no frames to evaluate")
    result = evaluate_predictions(frames, detections, metric, classes, fov_only=fov_only)
    result["ceiling"] = gt_oracle_ceiling(frames, metric, classes, fov_only=fov_only)
    result["fov_only"] = fov_only
    return result


def evaluate_model(
    model: PointDetector,
    frames: Iterable[LabelledFrame],
    metric: str = "kitti",
    fov_only: bool = False,
    *,
    classes: Sequence[str] | None = None,
    score_threshold: float | None = None,
    batch_size: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Predict on ``frames`` and score: :func:`score_predictions`'s dict plus inference
    ``"seconds"`` and ``"frames_per_s"``. ``classes`` default to the model's ``class_names``."""
    result, _, _ = predict_and_score(
        model,
        frames,
        metric,
        fov_only,
        classes=classes,
        score_threshold=score_threshold,
        batch_size=batch_size,
        progress=progress,
    )
    return result


def mean_class_ap(model: PointDetector, frames: Sequence[LabelledFrame], metric: str) -> float:
    """The one-number score of a model on labelled frames, as the adaptation gate and the tuner
    validate: the mean over classes with ground truth of the moderate 3D AP R40 (KITTI) or the
    LEVEL_1 AP (Waymo); 0 when no class has any."""
    result = evaluate_model(model, list(frames), metric=metric, progress=False)
    values = []
    for per_class in result["classes"].values():
        value = per_class["3d_r40"]["moderate"] if metric == "kitti" else per_class["ap_l1"]
        if value is not None:
            values.append(value)
    return float(np.mean(values)) if values else 0.0


def predict_and_score(
    model: PointDetector,
    frames: Iterable[LabelledFrame],
    metric: str = "kitti",
    fov_only: bool = False,
    *,
    classes: Sequence[str] | None = None,
    score_threshold: float | None = None,
    batch_size: int = 1,
    progress: bool = True,
) -> tuple[dict[str, Any], list[LabelledFrame], list[Detections]]:
    """:func:`evaluate_model`'s result, and the frames (labels only) and detections behind it,
    for a caller that looks further into them (``dadt eval --errors``)."""
    check_metric(metric)
    if not classes:
        classes = tuple(getattr(model, "class_names", CLASS_NAMES))
    gt_frames, detections, seconds = predict_labels_only(
        model,
        frames,
        fov_only=fov_only,
        score_threshold=score_threshold,
        batch_size=batch_size,
        progress=progress,
    )
    result = score_predictions(gt_frames, detections, metric, classes, fov_only=fov_only)
    result["seconds"] = seconds
    result["frames_per_s"] = len(gt_frames) / max(seconds, 1e-9)
    return result, gt_frames, detections
