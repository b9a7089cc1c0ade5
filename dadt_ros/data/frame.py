"""A labelled LiDAR frame: what every reader and the simulator produce and every consumer takes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dadt_ros.boxes import as_boxes

#: Difficulty levels, KITTI's order. -1 means "not scored" (KITTI's ignore rules decide how).
DIFFICULTIES: tuple[str, ...] = ("easy", "moderate", "hard")


@dataclass
class LabelledFrame:
    """Points and boxes of one frame, in the LiDAR frame (see :mod:`dadt_ros.boxes`).

    ``points`` is float32 ``(N, 4)``: x, y, z and intensity normalised to 0..1 for the sensor.
    Optional ``ring`` holds the beam index per point when the source knows it.
    ``names`` are class strings per box (``Car``, ``Van``, ``DontCare``, ...), kept verbatim so
    evaluation can apply ignore rules. ``difficulty`` is 0/1/2 (easy/moderate/hard) or -1.
    ``meta`` holds anything source-specific (calibration matrices, image size, sensor name).
    """

    frame_id: str
    points: np.ndarray
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    names: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    difficulty: np.ndarray | None = None
    num_points: np.ndarray | None = None
    occlusion: np.ndarray | None = None
    truncation: np.ndarray | None = None
    ring: np.ndarray | None = None
    stamp_ns: int = 0
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=np.float32)
        if self.points.ndim != 2 or self.points.shape[1] < 4:
            raise ValueError(f"points must be (N, >=4), got {self.points.shape}")
        self.boxes = as_boxes(self.boxes)
        self.names = np.asarray(self.names, dtype=object).reshape(-1)
        if len(self.names) != len(self.boxes):
            raise ValueError(f"{len(self.names)} names for {len(self.boxes)} boxes")
        if self.difficulty is None:
            self.difficulty = np.zeros(len(self.boxes), dtype=np.int64)
        self.difficulty = np.asarray(self.difficulty, dtype=np.int64).reshape(-1)

    def select(self, keep: np.ndarray) -> LabelledFrame:
        """A copy holding only the boxes where ``keep`` is true (points unchanged)."""
        keep = np.asarray(keep, dtype=bool)

        def pick(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else np.asarray(a)[keep]

        return LabelledFrame(
            frame_id=self.frame_id,
            points=self.points,
            boxes=self.boxes[keep],
            names=self.names[keep],
            difficulty=pick(self.difficulty),
            num_points=pick(self.num_points),
            occlusion=pick(self.occlusion),
            truncation=pick(self.truncation),
            ring=self.ring,
            stamp_ns=self.stamp_ns,
            meta=dict(self.meta),
        )


@dataclass
class Detections:
    """Detector output for one frame: boxes ``(M, 7)`` (see :mod:`dadt_ros.boxes`), class
    names and scores."""

    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    names: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        self.boxes = as_boxes(self.boxes)
        self.names = np.asarray(self.names, dtype=object).reshape(-1)
        self.scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if not len(self.boxes) == len(self.names) == len(self.scores):
            raise ValueError(
                f"{len(self.boxes)} boxes, {len(self.names)} names, {len(self.scores)} scores"
            )

    def __len__(self) -> int:
        return len(self.boxes)
