"""Training pipeline over any sequence of :class:`LabelledFrame`: label mapping, augmentation,
range filter, shuffle, and collation into the detector's batch.

Label rule (KITTI's evaluation rule carried into training): a box of a trained class is a target;
``Van`` is neither positive nor negative for ``Car``, ``Person_sitting`` likewise for
``Pedestrian``, and ``DontCare`` for every class: the heatmap loss of those classes is masked over
the box footprint (see :func:`dadt_ros.models.center_targets.build_targets`). Any other name
(Truck, Tram, Misc, Sign, ...) is background. A trained-class box holding fewer than
``min_points`` LiDAR points (KITTI labels fully occluded objects from the image) cannot be learnt
from points: it becomes an ignore region of its class instead of a target.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from dadt_ros.boxes import CLASS_NAMES, count_points_in_boxes
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.train.augment import GroundTruthSampler, azimuth_mask, flip_y, rotate_z, scale

#: Name -> trained classes it masks (neither positive nor negative for them).
IGNORE_RULES: dict[str, tuple[str, ...]] = {
    "Van": ("Car",),
    "Person_sitting": ("Pedestrian",),
    "DontCare": CLASS_NAMES,
}


@dataclass
class AugmentConfig:
    """``rotation``: max |angle| (radians) of the global yaw rotation; ``scale``: global scale
    range; ``gt_sampling``: per-class object count a scene is filled up to (None: off)."""

    flip_y: bool = True
    rotation: float = math.pi / 4
    scale: tuple[float, float] = (0.95, 1.05)
    shuffle_points: bool = True
    gt_sampling: dict[str, int] | None = None

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> AugmentConfig:
        """The config of a dict (unknown keys are an error; None: the defaults)."""
        values = dict(values or {})
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown augmentation options {sorted(unknown)}")
        if "scale" in values:
            values["scale"] = tuple(float(v) for v in values["scale"])
        return cls(**values)


@dataclass
class DetectionDataset(torch.utils.data.Dataset):
    """``frames[i]`` is read lazily, so a reader that loads files on indexing stays lazy.

    ``fov_deg`` keeps only points within that horizontal angle of +x *before* augmentation (for
    data labelled only in a camera's view, e.g. KITTI); ``augment`` None means no augmentation.
    Augmentation randomness depends only on ``(seed, epoch, index)``: workers and resumes
    reproduce it exactly.
    """

    frames: Sequence[LabelledFrame]
    point_range: tuple[float, ...]
    class_names: tuple[str, ...] = CLASS_NAMES
    augment: AugmentConfig | None = None
    fov_deg: float | None = None
    min_points: int = 1
    seed: int = 0
    epoch: int = 0
    sampler: GroundTruthSampler | None = field(default=None, repr=False)
    #: Added to the teacher's z (m) so that DADT's teacher sees the scene from the source
    #: sensor's mounting height (:mod:`dadt_ros.beams.mounting`).
    teacher_z_shift: float = 0.0

    def __post_init__(self) -> None:
        self.class_names = tuple(self.class_names)
        self.point_range = tuple(float(v) for v in self.point_range)
        gt = self.augment.gt_sampling if self.augment else None
        if gt and self.sampler is None:
            unknown = set(gt) - set(self.class_names)
            if unknown:
                raise ValueError(f"gt_sampling names unknown classes {sorted(unknown)}")
            per_class = [int(gt.get(name, 0)) for name in self.class_names]
            # A generator: a lazy reader then holds one frame in memory at a time.
            self.sampler = GroundTruthSampler.from_frames(
                (self._cropped(f) for f in self.frames), self.class_names, per_class
            )

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        """Seed the augmentation of the coming epoch."""
        self.epoch = int(epoch)

    def _cropped(self, frame: LabelledFrame) -> LabelledFrame:
        if self.fov_deg is None:
            return frame
        keep = azimuth_mask(frame.points, self.fov_deg)
        cropped = frame.select(np.ones(len(frame.boxes), dtype=bool))
        cropped.points = frame.points[keep]
        return cropped

    def split_labels(self, frame: LabelledFrame) -> dict[str, np.ndarray]:
        """Targets (boxes, class index) and ignore regions (boxes, class flags) of a frame."""
        index = {name: i for i, name in enumerate(self.class_names)}
        labels = np.array([index.get(str(n), -1) for n in frame.names], dtype=np.int64)
        flags = np.array(
            [[c in IGNORE_RULES.get(str(n), ()) for c in self.class_names] for n in frame.names],
            dtype=bool,
        ).reshape(-1, len(self.class_names))
        target = labels >= 0
        if self.min_points > 0 and target.any():
            counts = frame.num_points
            if counts is None or self.fov_deg is not None:  # absent, or stale after the crop
                counts = np.zeros(len(labels), dtype=np.int64)
                counts[target] = count_points_in_boxes(frame.points, frame.boxes[target])
            empty = target & (np.asarray(counts) < self.min_points)
            flags[empty, labels[empty]] = True
            target &= ~empty
        ignored = flags.any(axis=1)
        return {
            "gt_boxes": frame.boxes[target],
            "gt_labels": labels[target],
            "ignore_boxes": frame.boxes[ignored],
            "ignore_classes": flags[ignored],
        }

    def __getitem__(self, item: int) -> dict[str, Any]:
        frame = self._cropped(self.frames[item])
        sample = self.split_labels(frame)
        # Columns past intensity ride along through augmentation: a 5th column marks the
        # points the DADT teacher keeps (its PLBG mask), so both views see the same scene.
        points = frame.points.copy()
        boxes = sample["gt_boxes"]
        labels = sample["gt_labels"]
        ignore = sample["ignore_boxes"]
        rng = np.random.default_rng([self.seed, self.epoch, item])
        if self.augment is not None:
            aug = self.augment
            if self.sampler is not None:
                points, boxes, labels = self.sampler.paste(points, boxes, labels, ignore, rng)
            if aug.flip_y and rng.random() < 0.5:
                points, (boxes, ignore) = flip_y(points, [boxes, ignore])
            if aug.rotation > 0:
                angle = rng.uniform(-aug.rotation, aug.rotation)
                points, (boxes, ignore) = rotate_z(points, [boxes, ignore], angle)
            if aug.scale != (1.0, 1.0):
                points, (boxes, ignore) = scale(points, [boxes, ignore], rng.uniform(*aug.scale))
        lo, hi = np.asarray(self.point_range[:3]), np.asarray(self.point_range[3:])
        points = points[((points[:, :3] >= lo) & (points[:, :3] < hi)).all(axis=1)]
        centre_in = ((boxes[:, :2] >= lo[:2]) & (boxes[:, :2] < hi[:2])).all(axis=1)
        if self.augment is not None and self.augment.shuffle_points:
            points = points[rng.permutation(len(points))]
        out = {
            "frame_id": frame.frame_id,
            "points": points[:, :4].astype(np.float32),
            "gt_boxes": boxes[centre_in].astype(np.float32),
            "gt_labels": labels[centre_in],
            "ignore_boxes": ignore.astype(np.float32),
            "ignore_classes": sample["ignore_classes"],
        }
        if points.shape[1] > 4:
            teacher = points[points[:, 4] > 0.5, :4].astype(np.float32)
            if self.teacher_z_shift:
                teacher[:, 2] += self.teacher_z_shift
                teacher = teacher[((teacher[:, :3] >= lo) & (teacher[:, :3] < hi)).all(axis=1)]
            out["teacher_points"] = teacher
        return out

    def summary(self) -> dict[str, Any]:
        """Plain-typed description of the data (for checkpoints): frames and objects per name."""
        names: Counter = Counter()
        for frame in self.frames:
            names.update(str(n) for n in frame.names)
        return {
            "num_frames": len(self.frames),
            "objects": dict(sorted(names.items())),
            "point_range": list(self.point_range),
            "fov_deg": self.fov_deg,
            "min_points": self.min_points,
        }


def _pad(arrays: list[np.ndarray], width: int, fill: float, dtype: torch.dtype) -> torch.Tensor:
    longest = max((len(a) for a in arrays), default=0)
    out = torch.full((len(arrays), longest, width), fill, dtype=dtype)
    for i, a in enumerate(arrays):
        if len(a):
            out[i, : len(a)] = torch.as_tensor(np.asarray(a).reshape(len(a), width), dtype=dtype)
    return out


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack samples into the detector's batch: ``points`` ``(N, 5)`` with the frame index first,
    padded ``gt_boxes`` ``(B, M, 7)`` / ``gt_labels`` ``(B, M)`` (-1 pads), ``ignore_boxes``
    ``(B, K, 7)`` / ``ignore_classes`` ``(B, K, C)``."""
    points = [
        np.hstack([np.full((len(s["points"]), 1), i, np.float32), s["points"]])
        for i, s in enumerate(samples)
    ]
    classes = samples[0]["ignore_classes"].shape[1] if samples else 0
    batch = {
        "frame_ids": [s["frame_id"] for s in samples],
        "batch_size": len(samples),
        "points": torch.from_numpy(
            np.concatenate(points) if points else np.zeros((0, 5), np.float32)
        ),
        "gt_boxes": _pad([s["gt_boxes"] for s in samples], 7, 0.0, torch.float32),
        "gt_labels": _pad([s["gt_labels"] for s in samples], 1, -1, torch.int64).squeeze(-1),
        "ignore_boxes": _pad([s["ignore_boxes"] for s in samples], 7, 0.0, torch.float32),
        "ignore_classes": _pad([s["ignore_classes"] for s in samples], classes, 0, torch.bool),
    }
    if samples and all("teacher_points" in s for s in samples):
        teacher = [
            np.hstack([np.full((len(s["teacher_points"]), 1), i, np.float32), s["teacher_points"]])
            for i, s in enumerate(samples)
        ]
        batch["teacher_points"] = torch.from_numpy(np.concatenate(teacher))
    return batch


def batch_to(batch: dict[str, Any], device: torch.device | str) -> dict[str, Any]:
    """The batch with every tensor moved to ``device``."""
    return {
        k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v
        for k, v in batch.items()
    }
