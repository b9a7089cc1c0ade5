"""How high a LiDAR sits above the road, estimated from its clouds.

A detector learns the height of the road below its sensor: the shipped model, pre-trained on a
Pandar40 mounted 1.6 m up, scores Car 3D AP 1.6 on a Waymo-64 mounted 2.18 m up but BEV AP 41
(docs/results/session3.md). DADT's teacher is meant to see the target scene as the source
sensor would; :func:`estimate_mount_height` gives the height to shift its cloud by, and
:class:`HeightShiftedModel` runs a model on clouds seen from another height.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import numpy as np

from dadt_ros.beams.spherical import BeamError
from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.data.frame import Detections

#: The road is looked for between these horizontal ranges (m): near enough that slopes and
#: curvature move it little, far enough to leave the car's own body out.
NEAR_RANGE = (3.0, 15.0)
BIN_M = 0.04
MIN_GROUND_POINTS = 50


def ground_height(points: np.ndarray) -> float:
    """The road's z in the sensor frame (negative): the densest 4 cm layer of near-field points,
    refined to the median z within 10 cm of it. Raises :class:`BeamError` without enough of
    them."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise BeamError(f"points must be (N, >=3), got shape {pts.shape}")
    xyz = pts[:, :3].astype(np.float64)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    z = xyz[(r >= NEAR_RANGE[0]) & (r <= NEAR_RANGE[1]) & (xyz[:, 2] < 0.0), 2]
    if len(z) < MIN_GROUND_POINTS:
        raise BeamError(
            f"{len(z)} points below the sensor within {NEAR_RANGE[0]:g}-{NEAR_RANGE[1]:g} m: "
            "too few to find the road"
        )
    edges = np.arange(z.min(), 0.0 + BIN_M, BIN_M)
    counts, edges = np.histogram(z, bins=edges)
    peak = 0.5 * (edges[np.argmax(counts)] + edges[np.argmax(counts) + 1])
    return float(np.median(z[np.abs(z - peak) <= 0.10]))


def estimate_mount_height(clouds: Iterable[np.ndarray]) -> float:
    """The sensor's height above the road (m, positive): the median over ``clouds`` of
    ``-ground_height``; clouds with too few near-field ground points are left out."""
    heights = []
    for points in clouds:
        try:
            heights.append(-ground_height(points))
        except BeamError:
            continue
    if not heights:
        raise BeamError("no cloud shows enough road near the sensor to estimate its height")
    return float(np.median(heights))


class HeightShiftedModel:
    """``model`` fed clouds moved up by ``z_shift`` metres, its boxes moved back: the scene as a
    sensor ``z_shift`` lower would see it (e.g. a Waymo-64 cloud, 2.18 m up, given to a model
    trained on a Pandar40 at 1.6 m: 0.58)."""

    def __init__(self, model: Any, z_shift: float) -> None:
        self.model = model
        self.z_shift = float(z_shift)
        self.class_names = getattr(model, "class_names", CLASS_NAMES)

    def predict(
        self, points_list: list[np.ndarray], score_threshold: float | None = None
    ) -> list[Detections]:
        """The wrapped model's detections of the clouds moved by ``z_shift``, moved back."""
        moved = []
        for points in points_list:
            points = np.array(points, dtype=np.float32, copy=True)
            points[:, 2] += self.z_shift
            moved.append(points)
        out = []
        for det in self.model.predict(moved, score_threshold=score_threshold):
            boxes = np.array(det.boxes, dtype=np.float64, copy=True)
            boxes[:, 2] -= self.z_shift
            out.append(dataclasses.replace(det, boxes=boxes))
        return out
