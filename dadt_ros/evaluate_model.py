"""Run a detector over labelled frames and score it (the core of ``dadt detect`` / ``dadt eval``).

Camera field of view (``fov_only``): KITTI labels only objects seen by camera 2, so a LiDAR
detector scored on KITTI gets only the points in that view, and both its detections and the ground
truth are kept only where they are *in view*: the box's projected 2D image box overlaps the
image (:func:`in_camera_view`). That test, not "centre inside the image", is used because KITTI
labels objects cut by the image border, whose centre may lie outside it; it is also what the
devkit's 2D-height rule sees. On real KITTI every label passes it; simulated roots label all
objects around the sensor, and the ground-truth side drops those out of view.

The R40 ceiling (:func:`gt_oracle_ceiling`): the KITTI devkit caps AP R40 at ``(N - 1) / 40``
for ``N <= 40`` scored ground truths (see :mod:`dadt_ros.eval.kitti_ap`), so results on small
splits are reported next to the AP of the ground truth itself.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.kitti import (
    DEFAULT_IMAGE_SIZE,
    KittiCalib,
    KittiDataset,
    KittiFormatError,
    KittiLabels,
    boxes_to_kitti_camera,
    fov_mask,
)
from dadt_ros.eval import EvaluationError, evaluate_kitti, evaluate_waymo
from dadt_ros.eval.image_boxes import image_boxes

METRICS: tuple[str, ...] = ("kitti", "waymo")


class PointDetector(Protocol):
    """What is needed of a model: :meth:`dadt_ros.models.Detector.predict`."""

    def predict(
        self, points_list: list[np.ndarray], score_threshold: float | None = None
    ) -> list[Detections]: ...


# ---------------------------------------------------------------------------------------------
# Frames in, points out


def parse_frame_range(text: str) -> slice:
    """``"A:B"`` (half-open, either end may be left out) or ``"A"`` (one frame) -> a slice of
    frame positions; :class:`ValueError` on anything else."""
    start_text, colon, stop_text = text.partition(":")
    try:
        start = int(start_text) if start_text.strip() else None
        stop = int(stop_text) if stop_text.strip() else None
    except ValueError:
        raise ValueError(f"frame range {text!r}: expected A:B with whole numbers") from None
    if not colon:
        if start is None:
            raise ValueError(f"frame range {text!r}: expected A:B with whole numbers")
        stop = start + 1
    if (start is not None and start < 0) or (stop is not None and stop < 0):
        raise ValueError(f"frame range {text!r}: positions must be >= 0")
    if start is not None and stop is not None and stop <= start:
        raise ValueError(f"frame range {text!r} selects no frames (B must be > A)")
    return slice(start, stop)


class KittiFrames(Sequence):
    """Frames of a :class:`KittiDataset` at the given positions, read lazily."""

    def __init__(self, dataset: KittiDataset, positions: Sequence[int]) -> None:
        self.dataset = dataset
        self.positions = list(positions)

    def __len__(self) -> int:
        return len(self.positions)

    def __getitem__(self, index: int | slice) -> LabelledFrame | KittiFrames:  # type: ignore[override]
        if isinstance(index, slice):
            return KittiFrames(self.dataset, self.positions[index])
        return self.dataset[self.positions[index]]


def _waymo_frames(path: Path, frame_range: slice) -> Iterator[LabelledFrame]:
    from dadt_ros.data.waymo import read_waymo_frames

    for frame in itertools.islice(read_waymo_frames(path), frame_range.start, frame_range.stop):
        if frame.meta.get("has_points") is False:
            raise ValueError(
                f"{path}: frame {frame.frame_id} holds no LiDAR points ("
                f"{frame.meta.get('points_note', 'no TOP range image')}): nothing to detect on"
            )
        yield frame


def load_frames(
    data: str | Path,
    *,
    split: str | None = None,
    frame_range: slice | None = None,
    require_calib: bool = False,
) -> Iterable[LabelledFrame]:
    """Labelled frames of a KITTI object-layout root (real or simulated) or of a Waymo v1
    ``.tfrecord`` file, optionally one ``split`` (KITTI ``ImageSets/<split>.txt``) and a range of
    positions in it. ``require_calib`` refuses a KITTI frame without ``calib/<id>.txt`` up front
    and a Waymo file altogether (camera-frame output needs the KITTI camera)."""
    data = Path(data)
    frame_range = frame_range or slice(None)
    if data.is_file() and ".tfrecord" in data.name:
        if require_calib:
            raise ValueError(f"{data}: a Waymo record has no KITTI camera calibration")
        if split is not None:
            raise ValueError("--split names a KITTI ImageSets file; a Waymo record has none")
        return _waymo_frames(data, frame_range)
    dataset = KittiDataset(data, split=split)
    positions = range(len(dataset))[frame_range]
    if len(positions) == 0:
        raise ValueError(f"{data}: no frames selected ({len(dataset)} in the dataset)")
    calib_dir = dataset.training / "calib"
    missing = [
        dataset.frame_ids[i]
        for i in positions
        if not (calib_dir / f"{dataset.frame_ids[i]}.txt").is_file()
    ]
    if missing:
        raise KittiFormatError(
            f"{calib_dir}: {len(missing)} frame(s) have no calibration file, e.g. {missing[0]}.txt "
            "(a KITTI-layout root needs one per frame)"
        )
    return KittiFrames(dataset, positions)


def _camera(frame: LabelledFrame) -> tuple[KittiCalib, tuple[int, int]]:
    calib = frame.meta.get("calib")
    if calib is None:
        raise ValueError(
            f"frame {frame.frame_id} has no camera calibration: the camera field of view and "
            "KITTI result files need a KITTI calib"
        )
    return calib, tuple(frame.meta.get("image_size") or DEFAULT_IMAGE_SIZE)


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
    calib, image_size = _camera(frame)
    keep = in_camera_view(frame.boxes, calib, image_size)
    keep |= np.array([str(n).lower() == "dontcare" for n in frame.names], dtype=bool)
    return frame if keep.all() else _select_gt(frame, keep)


def _labels_only(frame: LabelledFrame) -> LabelledFrame:
    """The frame without its points, so a long evaluation does not hold every scan."""
    return dataclasses.replace(frame, points=np.zeros((0, 4), dtype=np.float32), ring=None)


# ---------------------------------------------------------------------------------------------
# Inference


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
    that view are dropped (see the module docstring).
    """
    import torch
    from tqdm import tqdm

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    total = len(frames) if isinstance(frames, Sequence) else None
    bar = tqdm(total=total, unit="frame", desc="detect", disable=not progress)
    iterator = iter(frames)
    try:
        while batch := list(itertools.islice(iterator, batch_size)):
            cameras = [_camera(f) if fov_only else (None, DEFAULT_IMAGE_SIZE) for f in batch]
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
                if fov_only and len(det):
                    keep = in_camera_view(det.boxes, calib, size)
                    det = Detections(det.boxes[keep], det.names[keep], det.scores[keep])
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


def detections_to_kitti(detections: Detections, frame: LabelledFrame) -> KittiLabels:
    """A KITTI result file's rows for one frame's detections (camera-frame boxes, alpha, score).

    The 2D box is the one our evaluator derives (corners projected with P2, cut at the camera's
    near plane, clipped to the image), so an external KITTI evaluator applies the same
    2D-height rule to these files as :func:`evaluate_predictions` does.
    """
    calib, size = _camera(frame)
    labels = boxes_to_kitti_camera(
        detections.boxes, calib, detections.names, detections.scores, size
    )
    labels.bbox = image_boxes(detections.boxes, calib, size)
    return labels


# ---------------------------------------------------------------------------------------------
# Scoring


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise EvaluationError(f"unknown metric {metric!r}; choose from {list(METRICS)}")


def evaluate_predictions(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    metric: str = "kitti",
    classes: Sequence[str] = CLASS_NAMES,
    *,
    fov_only: bool = False,
) -> dict:
    """KITTI AP R40 (3D and BEV) or Waymo LEVEL_1 AP/APH of ``detections`` on ``frames``.

    With ``fov_only`` only ground truth in camera 2's view is scored (detections are expected
    to be restricted already, as :func:`predict_frames` does).
    """
    _check_metric(metric)
    if fov_only:
        frames = [restrict_to_camera_view(f) for f in frames]
    if metric == "kitti":
        return evaluate_kitti(frames, detections, classes=classes)
    return evaluate_waymo(frames, detections, classes=classes)


def oracle_detections(frame: LabelledFrame, metric: str = "kitti") -> Detections:
    """The frame's own ground truth as detections of score 1: every box the metric scores
    (not DontCare or boxes without a 3D extent; for Waymo not boxes without points either)."""
    _check_metric(metric)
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
) -> dict:
    """AP of the ground truth itself, per class, same structure as the ``"classes"`` entry of
    :func:`evaluate_predictions`: what a perfect detector scores on these frames."""
    if fov_only:
        frames = [restrict_to_camera_view(f) for f in frames]
    oracle = [oracle_detections(f, metric) for f in frames]
    return evaluate_predictions(frames, oracle, metric, classes)["classes"]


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
    """Predict on ``frames`` and score: :func:`evaluate_predictions`'s dict plus ``"ceiling"``
    (:func:`gt_oracle_ceiling`), ``"fov_only"``, and inference ``"seconds"`` and
    ``"frames_per_s"``. ``classes`` default to the model's ``class_names``."""
    _check_metric(metric)
    classes = tuple(classes or getattr(model, "class_names", CLASS_NAMES))
    gt_frames, detections = [], []
    start = time.perf_counter()
    for frame, det in iter_predictions(
        model,
        frames,
        score_threshold=score_threshold,
        fov_only=fov_only,
        batch_size=batch_size,
        progress=progress,
    ):
        gt_frames.append(_labels_only(frame))
        detections.append(det)
    seconds = time.perf_counter() - start
    if not gt_frames:
        raise EvaluationError("no frames to evaluate")
    result = evaluate_predictions(gt_frames, detections, metric, classes, fov_only=fov_only)
    result["ceiling"] = gt_oracle_ceiling(gt_frames, metric, classes, fov_only=fov_only)
    result["fov_only"] = fov_only
    result["seconds"] = seconds
    result["frames_per_s"] = len(gt_frames) / max(seconds, 1e-9)
    return result


def low_beam_frames(
    frames: Iterable[LabelledFrame],
    target_beams: int | None = None,
    source_elevations_deg: Sequence[float] | None = None,
) -> Iterator[LabelledFrame]:
    """``frames`` with their clouds PLBG-resampled (what DADT's teacher sees); the labels stay
    those of the full cloud, so a score measures the model on the sparser view of the scene."""
    from dadt_ros.beams import pseudo_low_beam

    for frame in frames:
        result = pseudo_low_beam(
            frame.points,
            target_beams,
            source_elevations_deg=source_elevations_deg,
            ring=frame.ring,
        )
        mask = result.mask
        ring = None if frame.ring is None else frame.ring[mask]
        yield dataclasses.replace(frame, points=frame.points[mask], ring=ring)


def load_model(path: str | Path | None = None) -> tuple[Any, Any]:
    """``(Detector, CheckpointMeta)`` from ``path``, or from the shipped checkpoint when None,
    prepared for serving on this machine (:mod:`dadt_ros.models.serving`)."""
    from dadt_ros.models.serving import load_for_serving

    model, meta, _ = load_for_serving(path)
    return model, meta
