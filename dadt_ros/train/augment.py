"""Global augmentations on a frame's points and boxes (numpy), and ground-truth sampling.

Every transform moves points and *all* box sets (targets and ignore regions) together, so points
inside a box stay inside it (tested).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from dadt_ros.boxes import points_in_boxes, wrap_angle
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.models.nms import bev_iou_matrix


def flip_y(points: np.ndarray, boxes: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Mirror left/right (y -> -y): heading yaw -> -yaw."""
    points = points.copy()
    points[:, 1] = -points[:, 1]
    out = []
    for b in boxes:
        b = b.copy()
        b[:, 1] = -b[:, 1]
        b[:, 6] = wrap_angle(-b[:, 6])
        out.append(b)
    return points, out


def rotate_z(
    points: np.ndarray, boxes: list[np.ndarray], angle: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Rotate the whole scene counter-clockwise by ``angle`` radians about the sensor's z axis."""
    cos, sin = np.cos(angle), np.sin(angle)
    rot = np.array([[cos, -sin], [sin, cos]], dtype=np.float64)
    points = points.copy()
    points[:, :2] = (points[:, :2].astype(np.float64) @ rot.T).astype(points.dtype)
    out = []
    for b in boxes:
        b = b.copy()
        b[:, :2] = b[:, :2] @ rot.T
        b[:, 6] = wrap_angle(b[:, 6] + angle)
        out.append(b)
    return points, out


def scale(
    points: np.ndarray, boxes: list[np.ndarray], factor: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Scale the scene about the sensor origin: positions and box sizes by ``factor``."""
    points = points.copy()
    points[:, :3] *= factor
    out = []
    for b in boxes:
        b = b.copy()
        b[:, :6] *= factor
        out.append(b)
    return points, out


def azimuth_mask(points: np.ndarray, fov_deg: float) -> np.ndarray:
    """Points within ``fov_deg / 2`` of +x (forward), seen from the sensor."""
    azimuth = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
    return np.abs(azimuth) <= fov_deg / 2


@dataclass
class SampledObject:
    """One labelled object cut from a frame for copy-paste: its box, class and points."""

    box: np.ndarray
    label: int
    points: np.ndarray


@dataclass
class GroundTruthSampler:
    """Pastes objects cut from the training frames into a scene (SECOND's ground-truth
    augmentation), at their recorded place, so height above ground and range stay realistic.
    ``per_class`` is the number of objects of each class a scene should reach."""

    objects: list[list[SampledObject]]
    per_class: list[int]
    min_points: int = 5

    @classmethod
    def from_frames(
        cls,
        frames: Iterable[LabelledFrame],
        class_names: Sequence[str],
        per_class: Sequence[int],
        min_points: int = 5,
    ) -> GroundTruthSampler:
        """The objects of ``frames`` whose classes are in ``class_names``, with their points."""
        objects: list[list[SampledObject]] = [[] for _ in class_names]
        for frame in frames:
            for index, name in enumerate(frame.names):
                if name not in class_names:
                    continue
                box = frame.boxes[index]
                inside = points_in_boxes(frame.points, box[None])[:, 0]
                if inside.sum() >= min_points:
                    label = list(class_names).index(name)
                    objects[label].append(
                        SampledObject(box.copy(), label, frame.points[inside].copy())
                    )
        return cls(objects, list(per_class), min_points)

    def __len__(self) -> int:
        return sum(len(o) for o in self.objects)

    def paste(
        self,
        points: np.ndarray,
        boxes: np.ndarray,
        labels: np.ndarray,
        blocked: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Add sampled objects that overlap no box in ``boxes`` or ``blocked`` (BEV IoU 0);
        scene points inside a pasted box are removed first."""
        blocked = blocked[(blocked[:, 3:5] > 0).all(axis=1)]
        occupied = np.concatenate([boxes, blocked])
        new_boxes, new_labels, new_points = [], [], []
        for label, pool in enumerate(self.objects):
            need = self.per_class[label] - int((labels == label).sum())
            if need <= 0 or not pool:
                continue
            for choice in rng.choice(len(pool), size=min(need, len(pool)), replace=False):
                candidate = pool[choice]
                if len(occupied) and bev_iou_matrix(candidate.box[None], occupied).max() > 0:
                    continue
                occupied = np.concatenate([occupied, candidate.box[None]])
                new_boxes.append(candidate.box)
                new_labels.append(label)
                new_points.append(candidate.points)
        if not new_boxes:
            return points, boxes, labels
        pasted = np.stack(new_boxes)
        keep = ~points_in_boxes(points, pasted).any(axis=1)
        points = np.concatenate([points[keep], *new_points])
        return (
            points,
            np.concatenate([boxes, pasted]),
            np.concatenate([labels, np.asarray(new_labels, dtype=labels.dtype)]),
        )
