"""BEV features of a detector for the DADT figures: pooled ground-truth object features (the
UMAP plots, paper Figs. 1, 3, 4) and a class's context-similarity map (paper Fig. 5).

Both read ``F = f(points)`` exactly as the DADT losses do (:mod:`dadt_ros.dadt.losses`), so the
figures show the quantities the regularisers act on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.dadt.losses import BevGeometry, pool_object_features
from dadt_ros.dadt.objective import bev_geometry
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.models.detector import Detector, unwrap
from dadt_ros.models.voxelize import points_to_batch

PointsFn = Callable[[LabelledFrame], np.ndarray]


class FeatureError(ValueError):
    """Bad input to the feature extraction (unknown class, no objects, mismatched sets)."""


@dataclass
class ObjectFeatureSet:
    """Pooled BEV features of ground-truth objects, one row per object.

    ``class_index`` indexes ``class_names``; ``frame_index`` indexes the frames passed to
    :func:`object_features`; ``distance`` is the object's xy range from the sensor, metres.
    """

    features: np.ndarray  # (N, C) float32
    class_index: np.ndarray  # (N,) int64
    frame_index: np.ndarray  # (N,) int64
    distance: np.ndarray  # (N,) float64
    class_names: tuple[str, ...] = CLASS_NAMES

    def __len__(self) -> int:
        return len(self.features)

    def select(self, keep: np.ndarray) -> ObjectFeatureSet:
        """The objects where boolean ``keep`` is true."""
        keep = np.asarray(keep, dtype=bool)
        return ObjectFeatureSet(
            self.features[keep],
            self.class_index[keep],
            self.frame_index[keep],
            self.distance[keep],
            self.class_names,
        )

    def of_class(self, name: str) -> ObjectFeatureSet:
        if name not in self.class_names:
            raise FeatureError(f"class {name!r} not in {list(self.class_names)}")
        return self.select(self.class_index == self.class_names.index(name))


def low_beam_points(target_beams: int, **plbg_options) -> PointsFn:
    """A ``points_fn`` feeding the model a PLBG copy of each frame with ``target_beams`` beams
    (the frame's own ring index is used when it has one), as for paper Fig. 3."""
    from dadt_ros.beams import pseudo_low_beam

    def points(frame: LabelledFrame) -> np.ndarray:
        return pseudo_low_beam(frame.points, target_beams, ring=frame.ring, **plbg_options).points

    return points


def _inside_grid(boxes: np.ndarray, geometry: BevGeometry, height: int, width: int) -> np.ndarray:
    """Boxes whose centre lies on the BEV map: pooling clamps the others to an edge cell."""
    x_max = geometry.x_min + width * geometry.cell_x
    y_max = geometry.y_min + height * geometry.cell_y
    return (
        (boxes[:, 0] >= geometry.x_min)
        & (boxes[:, 0] < x_max)
        & (boxes[:, 1] >= geometry.y_min)
        & (boxes[:, 1] < y_max)
    )


def _target_boxes(
    frame: LabelledFrame, classes: Sequence[str], geometry: BevGeometry, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    index = {name: i for i, name in enumerate(classes)}
    labels = np.array([index.get(str(n), -1) for n in frame.names], dtype=np.int64)
    keep = (labels >= 0) & _inside_grid(frame.boxes, geometry, height, width)
    return frame.boxes[keep], labels[keep]


def _bev(detector: Detector, points: np.ndarray) -> torch.Tensor:
    """``(1, C, H, W)`` float32 BEV map of one cloud (eval mode, no gradients)."""
    batch = points_to_batch([points], detector.device)
    return detector.extract_bev(batch).float()


class _EvalMode:
    """Eval mode and no_grad for the block, restoring the model's training flag after."""

    def __init__(self, model: nn.Module) -> None:
        self.model = model
        self.no_grad = torch.no_grad()

    def __enter__(self) -> None:
        self.was_training = self.model.training
        self.model.eval()
        self.no_grad.__enter__()

    def __exit__(self, *exc) -> None:
        self.no_grad.__exit__(*exc)
        self.model.train(self.was_training)


def object_features(
    model: nn.Module,
    frames: Sequence[LabelledFrame],
    *,
    max_frames: int | None = None,
    classes: Sequence[str] = CLASS_NAMES,
    points_fn: PointsFn | None = None,
) -> ObjectFeatureSet:
    """BEV features ``z_i`` of the ground-truth objects of ``classes`` in the first
    ``max_frames`` frames, pooled over the cells inside each box as the object similarity loss
    pools them. Boxes whose centre is off the BEV map are skipped. ``points_fn(frame)`` gives
    the cloud fed to the model (default: ``frame.points``)."""
    detector = unwrap(model)
    classes = tuple(classes)
    if not classes:
        raise FeatureError("classes is empty")
    if max_frames is not None and max_frames < 0:
        raise FeatureError(f"max_frames must be >= 0, got {max_frames}")
    frames = list(frames)[:max_frames]
    geometry = bev_geometry(detector)
    height, width = detector.bev_grid.height, detector.bev_grid.width
    feats, class_idx, frame_idx, dists = [], [], [], []
    with _EvalMode(detector):
        for index, frame in enumerate(frames):
            boxes, labels = _target_boxes(frame, classes, geometry, height, width)
            if len(boxes) == 0:
                continue
            points = frame.points if points_fn is None else points_fn(frame)
            bev = _bev(detector, points)
            pooled = pool_object_features(
                bev,
                [torch.as_tensor(boxes, dtype=torch.float32, device=bev.device)],
                [torch.as_tensor(labels, device=bev.device)],
                geometry,
            )
            feats.append(pooled.features.cpu().numpy())
            class_idx.append(labels)
            frame_idx.append(np.full(len(boxes), index, dtype=np.int64))
            dists.append(np.hypot(boxes[:, 0], boxes[:, 1]))
    if not feats:
        return ObjectFeatureSet(
            np.zeros((0, detector.bev_channels), np.float32),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.float64),
            classes,
        )
    return ObjectFeatureSet(
        np.concatenate(feats).astype(np.float32),
        np.concatenate(class_idx),
        np.concatenate(frame_idx),
        np.concatenate(dists),
        classes,
    )


def class_context_similarity(
    bev: torch.Tensor, boxes: torch.Tensor, geometry: BevGeometry, *, scaled: bool = True
) -> np.ndarray:
    """Context similarity of one frame's objects over its map ``bev`` (``(C, H, W)`` or
    ``(1, C, H, W)``): ``mean_i(z_i) . F`` per cell, the factor the context similarity loss
    multiplies ``F`` by (``scaled``: divided by sqrt(C), as there). Returns ``(H, W)``."""
    if bev.ndim == 3:
        bev = bev[None]
    if bev.ndim != 4 or bev.shape[0] != 1:
        raise FeatureError(f"bev must be (C, H, W) or (1, C, H, W), got {tuple(bev.shape)}")
    if len(boxes) == 0:
        raise FeatureError("no boxes to take the context similarity of")
    bev = bev.float()
    _, channels, height, width = bev.shape
    labels = torch.zeros(len(boxes), dtype=torch.long, device=bev.device)
    pooled = pool_object_features(bev, [boxes.to(bev.device).float()], [labels], geometry)
    query = pooled.features.mean(0)
    scale = channels**-0.5 if scaled else 1.0
    similarity = scale * (query @ bev[0].reshape(channels, -1))
    return similarity.reshape(height, width).cpu().numpy()


def context_similarity_map(
    model: nn.Module,
    frame: LabelledFrame,
    class_name: str,
    *,
    points_fn: PointsFn | None = None,
) -> np.ndarray:
    """``(H, W)`` context similarity of ``class_name`` in ``frame`` on the model's BEV grid
    (paper Fig. 5): the mean over the frame's objects of the class of ``z_i . F / sqrt(C)``."""
    detector = unwrap(model)
    geometry = bev_geometry(detector)
    height, width = detector.bev_grid.height, detector.bev_grid.width
    boxes, _ = _target_boxes(frame, (class_name,), geometry, height, width)
    if len(boxes) == 0:
        raise FeatureError(
            f"frame {frame.frame_id!r} has no {class_name!r} object on the model's BEV grid"
        )
    with _EvalMode(detector):
        points = frame.points if points_fn is None else points_fn(frame)
        bev = _bev(detector, points)
        return class_context_similarity(bev, torch.as_tensor(boxes, dtype=torch.float32), geometry)
