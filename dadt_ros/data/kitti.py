"""KITTI object-layout datasets as :class:`~dadt_ros.data.frame.LabelledFrame` s.

Layout (KITTI object devkit)::

    root/ImageSets/<split>.txt         optional frame ids, one a line
    root/training/velodyne/NNNNNN.bin  float32 x, y, z, reflectance (0..1)
    root/training/label_2/NNNNNN.txt   labels (absent for unlabelled frames)
    root/training/calib/NNNNNN.txt     calibration
    root/training/image_2/NNNNNN.png   optional; only its header is read (image size)
    root/training/sim_meta/NNNNNN.json optional, written by our simulator (difficulty per label)
    root/[training/]timestamps.txt     optional, one stamp a line for frame 0, 1, ...

Calibration and label parsing live in :mod:`dadt_ros.data.kitti_calib` and
:mod:`dadt_ros.data.kitti_labels`; their public names are re-exported here.
"""

from __future__ import annotations

import calendar
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dadt_ros.boxes import count_points_in_boxes
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.kitti_calib import (
    DEFAULT_IMAGE_SIZE,
    KittiCalib,
    KittiFormatError,
    fov_mask,
    read_calib,
    read_png_size,
    write_calib,
)
from dadt_ros.data.kitti_labels import (
    KittiLabels,
    boxes_to_kitti_camera,
    camera_to_lidar_boxes,
    kitti_difficulty,
    read_label,
    read_tracking_labels,
    write_label,
)

__all__ = [
    "DEFAULT_IMAGE_SIZE",
    "FRAME_PERIOD_NS",
    "KittiCalib",
    "KittiDataset",
    "KittiFormatError",
    "KittiLabels",
    "boxes_to_kitti_camera",
    "camera_to_lidar_boxes",
    "fov_mask",
    "kitti_difficulty",
    "read_calib",
    "read_label",
    "read_png_size",
    "read_timestamps",
    "read_tracking_labels",
    "read_velodyne",
    "write_calib",
    "write_label",
]

#: The HDL-64E in KITTI spins at 10 Hz (Geiger et al., IJRR 2013, sec. 2).
FRAME_PERIOD_NS = 100_000_000
_POINT_BYTES = 16  # four float32


def read_velodyne(path: str | Path) -> np.ndarray:
    """A KITTI ``.bin`` scan as float32 ``(N, 4)``; :class:`KittiFormatError` if its size is not
    a whole number of 16-byte points."""
    path = Path(path)
    size = path.stat().st_size
    if size % _POINT_BYTES:
        raise KittiFormatError(
            f"{path}: {size} bytes is not a multiple of {_POINT_BYTES} (float32 x, y, z, r)"
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def _count_points(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """:func:`count_points_in_boxes`, exact, but run only on points inside the axis-aligned
    hull of the boxes' bounding circles and only for boxes with a volume: a KITTI scan is
    360 degrees while labels sit in the camera's view, so this skips most of the work."""
    counts = np.zeros(len(boxes), dtype=np.int64)
    sized = np.flatnonzero(boxes[:, 3:6].min(axis=1) > 0) if len(boxes) else np.zeros(0, int)
    if len(sized) == 0 or len(points) == 0:
        return counts
    b = boxes[sized]
    radius = 0.5 * np.hypot(b[:, 3], b[:, 4])
    half = np.stack([radius, radius, b[:, 5] / 2.0], axis=1)
    lo, hi = (b[:, :3] - half).min(axis=0), (b[:, :3] + half).max(axis=0)
    xyz = points[:, :3]
    near = np.all((xyz >= lo) & (xyz <= hi), axis=1)
    counts[sized] = count_points_in_boxes(points[near], b)
    return counts


def _parse_stamp(path: Path, line_no: int, text: str) -> int:
    """Nanoseconds from ``seconds[.frac]`` or KITTI raw's ``YYYY-MM-DD HH:MM:SS.fffffffff`` (UTC
    assumed: KITTI raw does not say)."""
    whole, _, frac = text.partition(".")
    if frac and not frac.isdigit():
        raise KittiFormatError(f"{path}:{line_no}: bad timestamp {text!r}")
    frac_ns = int((frac + "000000000")[:9]) if frac else 0
    if whole.isdigit():
        return int(whole) * 1_000_000_000 + frac_ns
    try:
        seconds = calendar.timegm(time.strptime(whole, "%Y-%m-%d %H:%M:%S"))
    except ValueError:
        raise KittiFormatError(f"{path}:{line_no}: bad timestamp {text!r}") from None
    return seconds * 1_000_000_000 + frac_ns


def read_timestamps(path: str | Path) -> list[int]:
    """Stamps in nanoseconds, one per non-empty line (see :func:`_parse_stamp` for formats)."""
    path = Path(path)
    return [
        _parse_stamp(path, i, line.strip())
        for i, line in enumerate(path.read_text().splitlines(), start=1)
        if line.strip()
    ]


class KittiDataset:
    """Frames of a KITTI object-layout root as :class:`LabelledFrame` s (LiDAR frame boxes).

    ``split="train"`` reads ``root/ImageSets/train.txt`` (any name works); without a split every
    ``training/velodyne/*.bin`` is taken, sorted. ``fov_only`` keeps only points in camera 2's
    field of view (KITTI labels objects there only). ``num_points`` counts the returned points.
    """

    def __init__(self, root: str | Path, split: str | None = None, fov_only: bool = False):
        self.root = Path(root)
        self.training = self.root / "training"
        self.fov_only = fov_only
        velodyne = self.training / "velodyne"
        if not velodyne.is_dir():
            raise FileNotFoundError(f"{velodyne} not found: not a KITTI object-layout root")
        if split is None:
            self.frame_ids = sorted(p.stem for p in velodyne.glob("*.bin"))
        else:
            split_file = self.root / "ImageSets" / f"{split}.txt"
            if not split_file.is_file():
                raise FileNotFoundError(f"split file {split_file} not found")
            self.frame_ids = [t for t in split_file.read_text().split() if t]
            missing = [f for f in self.frame_ids if not (velodyne / f"{f}.bin").is_file()]
            if missing:
                raise KittiFormatError(
                    f"{split_file}: {len(missing)} frame(s) without a velodyne scan, "
                    f"e.g. {missing[0]}"
                )
        self._stamps = self._load_stamps()

    def _load_stamps(self) -> list[int] | None:
        for candidate in (self.training / "timestamps.txt", self.root / "timestamps.txt"):
            if candidate.is_file():
                return read_timestamps(candidate)
        return None

    def __len__(self) -> int:
        return len(self.frame_ids)

    def _stamp_ns(self, index: int, frame_id: str) -> int:
        # Frame numbers, not dataset positions, so a split keeps the true timing.
        number = int(frame_id) if frame_id.isdigit() else index
        if self._stamps is None:
            return number * FRAME_PERIOD_NS
        if number >= len(self._stamps):
            raise KittiFormatError(f"timestamps.txt has no line for frame {frame_id}")
        return self._stamps[number]

    def _image_size(self, frame_id: str) -> tuple[int, int]:
        png = self.training / "image_2" / f"{frame_id}.png"
        return read_png_size(png) if png.is_file() else DEFAULT_IMAGE_SIZE

    def _sim_meta(self, frame_id: str, n_labels: int) -> dict[str, Any] | None:
        path = self.training / "sim_meta" / f"{frame_id}.json"
        if not path.is_file():
            return None
        try:
            meta = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise KittiFormatError(f"{path}: not valid JSON ({exc})") from None
        difficulty = meta.get("difficulty") if isinstance(meta, dict) else None
        if not isinstance(difficulty, list) or len(difficulty) != n_labels:
            raise KittiFormatError(
                f"{path}: 'difficulty' must be a list of {n_labels} entries (one per label line)"
            )
        return meta

    def _ring(self, frame_id: str, num_points: int) -> np.ndarray | None:
        """The simulator's beam index per point (``sim_ring/NNNNNN.bin``, uint8), if present."""
        path = self.training / "sim_ring" / f"{frame_id}.bin"
        if not path.is_file():
            return None
        ring = np.fromfile(path, dtype=np.uint8)
        if len(ring) != num_points:
            raise KittiFormatError(f"{path}: {len(ring)} ring values for {num_points} points")
        return ring.astype(np.int64)

    def __getitem__(self, index: int) -> LabelledFrame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames")
        index %= len(self)
        frame_id = self.frame_ids[index]
        calib = read_calib(self.training / "calib" / f"{frame_id}.txt")
        image_size = self._image_size(frame_id)
        points = read_velodyne(self.training / "velodyne" / f"{frame_id}.bin")
        ring = self._ring(frame_id, len(points))
        if self.fov_only:
            keep = fov_mask(points, calib, image_size)
            points = points[keep]
            ring = None if ring is None else ring[keep]
        label_path = self.training / "label_2" / f"{frame_id}.txt"
        labels = read_label(label_path) if label_path.is_file() else KittiLabels()
        boxes = camera_to_lidar_boxes(labels, calib)
        difficulty = labels.difficulty()
        meta = {
            "calib": calib,
            "image_size": image_size,
            "bbox2d": labels.bbox,
            "alpha": labels.alpha,
            "source": "kitti",
        }
        sim = self._sim_meta(frame_id, len(labels))
        if sim is not None:
            difficulty = np.asarray(sim["difficulty"], dtype=np.int64)
            meta["sim_meta"] = sim
            if "sensor" in sim:
                meta["sensor"] = sim["sensor"]
        return LabelledFrame(
            frame_id=frame_id,
            points=points,
            boxes=boxes,
            names=labels.names,
            difficulty=difficulty,
            num_points=_count_points(points, boxes),
            occlusion=labels.occluded,
            truncation=labels.truncated,
            ring=ring,
            stamp_ns=self._stamp_ns(index, frame_id),
            meta=meta,
        )

    def __iter__(self) -> Iterator[LabelledFrame]:
        for i in range(len(self)):
            yield self[i]


def is_real_kitti(frame: LabelledFrame) -> bool:
    """Whether ``frame`` was read from real KITTI: a KITTI-layout frame with calibration and
    without the simulator's ``sim_meta`` record (:class:`KittiDataset` sets both in ``meta``)."""
    meta = frame.meta
    return meta.get("source") == "kitti" and "calib" in meta and "sim_meta" not in meta
