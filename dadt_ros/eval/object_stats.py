"""What the labelled objects of a set of frames look like to a LiDAR: how many points each gets
at what range, how those points spread over the box's height, their intensity, the boxes'
sizes, and how much of the scene above the road belongs to no labelled object.

Run on a real and a simulated root side by side (``dadt stats``), these are the measurements
behind the simulator's realism: a car whose cabin returns as many points as its body, or a
street with nothing but labelled objects above the road, trains a detector that fires on any
blob (``docs/source_model.md``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from dadt_ros.boxes import points_in_boxes
from dadt_ros.data.frame import LabelledFrame

#: Range bins (m, BEV distance from the sensor) of the points-per-object table.
RANGE_BINS: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0, 80.0)
#: A box's upper part: above this share of its height (where a car's windows are).
UPPER_SHARE = 0.6
#: Points this far above the road count as standing on it (kerbs and road noise below).
ABOVE_ROAD_M = 0.3


def _summary(values: Sequence[float] | np.ndarray) -> dict[str, float] | None:
    if not len(values):
        return None
    arr = np.asarray(values, dtype=float)
    return {
        "n": len(arr),
        "median": float(np.median(arr)),
        "mean": float(arr.mean()),
        "p10": float(np.percentile(arr, 10)),
        "p90": float(np.percentile(arr, 90)),
    }


class ObjectStats:
    """Accumulates per-object and per-frame numbers over frames (one pass, no clouds kept)."""

    def __init__(self, classes: Sequence[str], mount_height: float) -> None:
        self.classes = tuple(classes)
        self.ground_z = -float(mount_height)
        self.points: dict[str, dict[int, list[int]]] = {c: {} for c in classes}
        self.upper: dict[str, list[float]] = {c: [] for c in classes}
        self.intensity: dict[str, list[float]] = {c: [] for c in classes}
        self.dims: dict[str, list[np.ndarray]] = {c: [] for c in classes}
        self.unlabelled_above_road: list[float] = []
        self.cloud_intensity: list[float] = []
        self.frames = 0

    def add(self, frame: LabelledFrame) -> None:
        """Count the points, sizes and intensities of ``frame``'s labelled objects."""
        self.frames += 1
        points = frame.points
        real = frame.boxes[:, 3:6].min(axis=1) > 0 if len(frame.boxes) else np.zeros(0, bool)
        boxes = frame.boxes[real]
        names = frame.names[real]
        inside = points_in_boxes(points, boxes)
        if points.shape[1] > 3 and len(points):
            self.cloud_intensity.append(float(np.median(points[:, 3])))
        above = points[:, 2] > self.ground_z + ABOVE_ROAD_M
        self.unlabelled_above_road.append(float((above & ~inside.any(axis=1)).sum()))
        for j, (box, name) in enumerate(zip(boxes, names, strict=True)):
            name = str(name)
            if name not in self.points:
                continue
            mine = points[inside[:, j]]
            distance = float(np.hypot(box[0], box[1]))
            bin_index = int(np.searchsorted(RANGE_BINS, distance, side="right") - 1)
            self.points[name].setdefault(bin_index, []).append(len(mine))
            self.dims[name].append(box[3:6].copy())
            if len(mine) >= 20:
                bottom = box[2] - box[5] / 2
                self.upper[name].append(float((mine[:, 2] > bottom + UPPER_SHARE * box[5]).mean()))
                if mine.shape[1] > 3:
                    self.intensity[name].append(float(np.median(mine[:, 3])))

    def result(self) -> dict[str, Any]:
        """The statistics gathered so far, JSON-ready."""
        out: dict[str, Any] = {
            "frames": self.frames,
            "ground_z_m": self.ground_z,
            "unlabelled_points_above_road_per_frame": _summary(self.unlabelled_above_road),
            "cloud_median_intensity": _summary(self.cloud_intensity),
            "classes": {},
        }
        for c in self.classes:
            dims = np.asarray(self.dims[c]).reshape(-1, 3)
            bins = {}
            for i in range(len(RANGE_BINS) - 1):
                label = f"{RANGE_BINS[i]:g}-{RANGE_BINS[i + 1]:g} m"
                bins[label] = _summary(self.points[c].get(i, []))
            out["classes"][c] = {
                "objects": len(dims),
                "length_m": _summary(dims[:, 0]),
                "width_m": _summary(dims[:, 1]),
                "height_m": _summary(dims[:, 2]),
                "points_by_range": bins,
                "upper_share_of_points": _summary(self.upper[c]),
                "median_intensity": _summary(self.intensity[c]),
            }
        return out


def object_stats(
    frames: Iterable[LabelledFrame], classes: Sequence[str], mount_height: float
) -> dict[str, Any]:
    """:class:`ObjectStats` over ``frames``."""
    stats = ObjectStats(classes, mount_height)
    for frame in frames:
        stats.add(frame)
    return stats.result()


def format_stats(result: dict[str, Any], label: str = "") -> str:
    """The result as a few text lines per class."""

    def med(s: dict[str, float] | None, digits: int = 2) -> str:
        return "-" if s is None else f"{s['median']:.{digits}f}"

    head = f"{label}: " if label else ""
    lines = [
        f"{head}{result['frames']} frames; unlabelled points above the road per frame "
        f"{med(result['unlabelled_points_above_road_per_frame'], 0)}; cloud median intensity "
        f"{med(result['cloud_median_intensity'])}"
    ]
    for name, c in result["classes"].items():
        if not c["objects"]:
            lines.append(f"  {name}: none")
            continue
        by_range = ", ".join(
            f"{r} {med(s, 0)} (n={s['n']})" for r, s in c["points_by_range"].items() if s
        )
        lines.append(
            f"  {name}: {c['objects']} boxes, median l/w/h {med(c['length_m'])}/"
            f"{med(c['width_m'])}/{med(c['height_m'])} m; points per box by range: {by_range}; "
            f"share in the upper {1 - UPPER_SHARE:.0%} {med(c['upper_share_of_points'])}; "
            f"median intensity {med(c['median_intensity'])}"
        )
    return "\n".join(lines)
