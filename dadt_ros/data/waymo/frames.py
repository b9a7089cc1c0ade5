"""Waymo Open Dataset v1 frames as :class:`~dadt_ros.data.frame.LabelledFrame` s, no TensorFlow.

Range image -> points follows the convention of the dataset's public utilities
(``waymo_open_dataset/utils/range_image_utils.py`` and ``frame_utils.py``, read for the facts
only): row 0 is the *top* beam, so the calibration's ascending ``beam_inclinations`` are
reversed (or, when empty, ``H`` uniform values ``min + (i + 0.5) / H * (max - min)`` likewise
reversed); column ``c`` of ``W`` looks at vehicle-frame azimuth ``pi - (c + 0.5) * 2 pi / W``
(column 0 behind the car, sweeping clockwise seen from above), which is made sensor-relative by
subtracting the sensor's yaw ``atan2(E[1, 0], E[0, 0])`` of extrinsic ``E``; then
``(r cos(incl) cos(az), r cos(incl) sin(az), r sin(incl))`` goes through ``E`` to the vehicle
frame. Cells with range <= 0 hold no return. The per-pixel ego-motion pose of the TOP laser
(``range_image_pose_compressed``) is not applied: points are in the frame-start vehicle frame
to within the ego motion of one 0.1 s spin.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dadt_ros.boxes import count_points_in_boxes
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.waymo.errors import WaymoFormatError
from dadt_ros.data.waymo.proto import decode, encode
from dadt_ros.data.waymo.schema import (
    FRAME,
    LASER_TOP,
    MATRIX_FLOAT,
    OBJECTS,
    TYPE_CYCLIST,
    TYPE_PEDESTRIAN,
    TYPE_SIGN,
    TYPE_VEHICLE,
)
from dadt_ros.data.waymo.tfrecord import read_records

#: Waymo label types -> our class names.
CLASS_OF_TYPE: dict[int, str] = {
    TYPE_VEHICLE: "Car",
    TYPE_PEDESTRIAN: "Pedestrian",
    TYPE_CYCLIST: "Cyclist",
    TYPE_SIGN: "Sign",
}
_RANGE_CHANNELS = 4  # range, intensity, elongation, is_in_no_label_zone (dataset.proto)


def normalise_intensity(raw: np.ndarray) -> np.ndarray:
    """Waymo intensity is unbounded and heavy-tailed; ``tanh`` maps it into 0..1 (as common
    Waymo training pipelines do), the project's per-sensor normalisation for Waymo."""
    return np.tanh(np.maximum(np.asarray(raw, dtype=np.float32), 0.0))


@dataclass(frozen=True)
class LaserCalibration:
    """One laser's calibration: ``extrinsic`` maps its frame to the vehicle frame."""

    name: int
    extrinsic: np.ndarray
    beam_inclinations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    inclination_min: float | None = None
    inclination_max: float | None = None

    @classmethod
    def from_message(cls, msg: dict) -> LaserCalibration:
        """The calibration of a decoded ``LaserCalibration`` message."""
        return cls(
            name=int(msg.get("name", 0)),
            extrinsic=transform_matrix(msg.get("extrinsic"), "LaserCalibration.extrinsic"),
            beam_inclinations=np.asarray(msg.get("beam_inclinations", ()), dtype=np.float64),
            inclination_min=msg.get("beam_inclination_min"),
            inclination_max=msg.get("beam_inclination_max"),
        )

    def to_message(self) -> dict:
        """The calibration as a message dict for the encoder."""
        msg = {"name": self.name, "extrinsic": {"transform": self.extrinsic.ravel()}}
        if len(self.beam_inclinations):
            msg["beam_inclinations"] = self.beam_inclinations
        if self.inclination_min is not None:
            msg["beam_inclination_min"] = self.inclination_min
        if self.inclination_max is not None:
            msg["beam_inclination_max"] = self.inclination_max
        return msg

    def row_inclinations(self, height: int) -> np.ndarray:
        """Inclination of each range-image row, ``(height,)``, row 0 the top beam."""
        if len(self.beam_inclinations):
            if len(self.beam_inclinations) != height:
                raise WaymoFormatError(
                    f"laser {self.name}: {len(self.beam_inclinations)} beam inclinations for a "
                    f"range image of {height} rows"
                )
            return self.beam_inclinations[::-1].copy()
        if self.inclination_min is None or self.inclination_max is None:
            raise WaymoFormatError(f"laser {self.name}: no beam inclinations and no min/max")
        ascending = self.inclination_min + (np.arange(height) + 0.5) / height * (
            self.inclination_max - self.inclination_min
        )
        return ascending[::-1].copy()


def transform_matrix(msg: dict | None, what: str) -> np.ndarray:
    """A Transform message as a 4x4 matrix (identity when absent)."""
    if msg is None:
        return np.eye(4)
    values = np.asarray(msg.get("transform", ()), dtype=np.float64)
    if values.size != 16:
        raise WaymoFormatError(f"{what}: transform has {values.size} values, expected 16")
    return values.reshape(4, 4)


def decode_range_image(compressed: bytes) -> np.ndarray:
    """``range_image_compressed`` -> float32 ``(H, W, C)``."""
    try:
        raw = zlib.decompress(compressed)
    except zlib.error as exc:
        raise WaymoFormatError(f"range image is not zlib data ({exc})") from None
    matrix = decode(raw, MATRIX_FLOAT)
    dims = [int(d) for d in matrix.get("shape", {}).get("dims", ())]
    data = matrix["data"]
    if len(dims) != 3 or any(d <= 0 for d in dims) or int(np.prod(dims)) != data.size:
        raise WaymoFormatError(f"range image shape {dims} does not fit {data.size} values")
    return data.reshape(dims)


def encode_range_image(image: np.ndarray) -> bytes:
    """Float ``(H, W, C)`` -> ``range_image_compressed`` bytes (inverse of
    :func:`decode_range_image`)."""
    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 3:
        raise ValueError(f"range image must be (H, W, C), got {image.shape}")
    msg = {"data": image.ravel(), "shape": {"dims": list(image.shape)}}
    return zlib.compress(encode(msg, MATRIX_FLOAT))


@dataclass
class RangeImagePoints:
    """Returns of one range image: ``xyz`` (N, 3) in the vehicle frame, raw ``intensity``,
    ``elongation``, ``no_label_zone`` and the cell ``row`` (0 = top beam) / ``column``."""

    xyz: np.ndarray
    intensity: np.ndarray
    elongation: np.ndarray
    no_label_zone: np.ndarray
    row: np.ndarray
    column: np.ndarray


def range_image_to_points(image: np.ndarray, calibration: LaserCalibration) -> RangeImagePoints:
    """Convert an ``(H, W, 4)`` range image to vehicle-frame points (module docstring)."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] < _RANGE_CHANNELS:
        raise WaymoFormatError(f"range image must be (H, W, >=4), got {image.shape}")
    height, width = image.shape[:2]
    inclination = calibration.row_inclinations(height)
    extrinsic = calibration.extrinsic
    sensor_yaw = np.arctan2(extrinsic[1, 0], extrinsic[0, 0])
    azimuth = np.pi - (np.arange(width) + 0.5) * (2.0 * np.pi / width) - sensor_yaw
    row, column = np.nonzero(image[..., 0] > 0)
    cells = image[row, column].astype(np.float64)
    rng, incl, az = cells[:, 0], inclination[row], azimuth[column]
    sensor = (rng * np.cos(incl) * np.cos(az), rng * np.cos(incl) * np.sin(az), rng * np.sin(incl))
    # Multiply-adds, not ``@``: tiny-inner-dimension products in multithreaded OpenBLAS stall
    # on busy hosts (see dadt_ros.data.kitti_calib._affine).
    vehicle = np.stack([sum(r[k] * sensor[k] for k in range(3)) + r[3] for r in extrinsic[:3]], 1)
    return RangeImagePoints(
        xyz=vehicle.reshape(len(rng), 3),
        intensity=cells[:, 1],
        elongation=cells[:, 2],
        no_label_zone=cells[:, 3] > 0,
        row=row,
        column=column,
    )


def labels_to_boxes(labels: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Waymo laser labels -> our ``(M, 7)`` boxes and class names: the box centre is in the
    vehicle frame (x forward, y left, z up), ``length`` lies along ``heading``."""
    boxes = np.zeros((len(labels), 7))
    names = np.empty(len(labels), dtype=object)
    for i, label in enumerate(labels):
        box = label.get("box", {})
        boxes[i] = [
            box.get("center_x", 0.0),
            box.get("center_y", 0.0),
            box.get("center_z", 0.0),
            box.get("length", 0.0),
            box.get("width", 0.0),
            box.get("height", 0.0),
            box.get("heading", 0.0),
        ]
        names[i] = CLASS_OF_TYPE.get(int(label.get("type", 0)), "Unknown")
    return boxes, names


def _top_range_image(frame: dict) -> tuple[np.ndarray | None, LaserCalibration | None]:
    calibrations = [
        LaserCalibration.from_message(c)
        for c in frame.get("context", {}).get("laser_calibrations", [])
        if int(c.get("name", 0)) == LASER_TOP
    ]
    for laser in frame.get("lasers", []):
        if int(laser.get("name", 0)) != LASER_TOP:
            continue
        compressed = laser.get("ri_return1", {}).get("range_image_compressed", b"")
        if compressed:
            if not calibrations:
                raise WaymoFormatError("TOP range image without a TOP laser calibration")
            return decode_range_image(compressed), calibrations[0]
    return None, calibrations[0] if calibrations else None


def frame_from_message(frame: dict) -> LabelledFrame:
    """A decoded Frame message -> :class:`LabelledFrame` with the TOP LiDAR's first return.

    ``difficulty``: LEVEL_2 -> 1, anything else -> 0 (Waymo has two levels, not KITTI's three;
    the raw level is in ``meta["detection_difficulty_level"]``). ``ring`` is the range-image
    row (0 = top beam). A frame without a TOP range image has zero points and
    ``meta["has_points"] = False``.
    """
    context_name = frame.get("context", {}).get("name", "")
    timestamp = int(frame.get("timestamp_micros", 0))
    labels = frame.get("laser_labels", [])
    boxes, names = labels_to_boxes(labels)
    image, calibration = _top_range_image(frame)
    meta = {
        "source": "waymo",
        "sensor": "waymo_top",
        "context_name": context_name,
        "timestamp_micros": timestamp,
        "pose": transform_matrix(frame.get("pose"), "Frame.pose"),
        "calibration": calibration,
        "has_points": image is not None,
        "label_ids": [label.get("id", "") for label in labels],
        "num_lidar_points_in_box": np.array(
            [label.get("num_lidar_points_in_box", 0) for label in labels], dtype=np.int64
        ),
        "detection_difficulty_level": np.array(
            [label.get("detection_difficulty_level", 0) for label in labels], dtype=np.int64
        ),
    }
    if image is None:
        points, ring = np.zeros((0, 4), dtype=np.float32), None
        meta["points_note"] = "record holds no TOP range image (points stripped)"
    else:
        returns = range_image_to_points(image, calibration)
        points = np.concatenate(
            [returns.xyz, normalise_intensity(returns.intensity)[:, None]], axis=1
        )
        ring = returns.row
        meta["elongation"] = returns.elongation.astype(np.float32)
        meta["no_label_zone"] = returns.no_label_zone
        meta["range_image_shape"] = image.shape
    return LabelledFrame(
        frame_id=f"{context_name}_{timestamp}",
        points=points,
        boxes=boxes,
        names=names,
        difficulty=(meta["detection_difficulty_level"] == 2).astype(np.int64),
        num_points=count_points_in_boxes(points, boxes),
        ring=ring,
        stamp_ns=timestamp * 1000,
        meta=meta,
    )


def read_waymo_frames(path: str | Path) -> Iterator[LabelledFrame]:
    """Every Frame record of a Waymo v1 ``.tfrecord`` as a :class:`LabelledFrame`."""
    path = Path(path)
    for index, payload in enumerate(read_records(path)):
        try:
            yield frame_from_message(decode(payload, FRAME))
        except WaymoFormatError as exc:
            raise WaymoFormatError(f"{path}: record {index}: {exc}") from None


@dataclass
class WaymoObjects:
    """A Waymo metrics ``Objects`` proto: boxes (ours), class names, scores and identifiers."""

    boxes: np.ndarray
    names: np.ndarray
    scores: np.ndarray
    ids: list[str]
    context_names: list[str]
    frame_timestamp_micros: np.ndarray
    num_lidar_points_in_box: np.ndarray

    def __len__(self) -> int:
        return len(self.boxes)

    def to_detections(self) -> Detections:
        """The labels as :class:`~dadt_ros.data.frame.Detections`."""
        return Detections(boxes=self.boxes, names=self.names, scores=self.scores)


def read_waymo_objects(path: str | Path) -> WaymoObjects:
    """Parse a serialized Waymo metrics ``Objects`` file (e.g. ``gt.bin``, prediction files)."""
    path = Path(path)
    try:
        objects = decode(path.read_bytes(), OBJECTS)["objects"]
    except WaymoFormatError as exc:
        raise WaymoFormatError(f"{path}: {exc}") from None
    labels = [o.get("object", {}) for o in objects]
    boxes, names = labels_to_boxes(labels)
    return WaymoObjects(
        boxes=boxes,
        names=names,
        scores=np.array([o.get("score", 1.0) for o in objects], dtype=np.float64),
        ids=[label.get("id", "") for label in labels],
        context_names=[o.get("context_name", "") for o in objects],
        frame_timestamp_micros=np.array(
            [o.get("frame_timestamp_micros", 0) for o in objects], dtype=np.int64
        ),
        num_lidar_points_in_box=np.array(
            [label.get("num_lidar_points_in_box", 0) for label in labels], dtype=np.int64
        ),
    )


_KITTI_FORMAT_COLUMNS = 6  # x, y, z, intensity, elongation, timestamp (data README)


def read_waymo_kitti_bin(path: str | Path) -> LabelledFrame:
    """A Waymo scan exported in KITTI-style float32 ``N x 6`` (x, y, z, intensity, elongation,
    timestamp in microseconds) as an unlabelled :class:`LabelledFrame` (tanh intensity).

    The timestamp column is float32, so it is only good to about two minutes at 2019 epochs;
    ``stamp_ns`` uses it anyway, the elongation and raw column go to ``meta``.
    """
    path = Path(path)
    size = path.stat().st_size
    if size % (4 * _KITTI_FORMAT_COLUMNS):
        raise WaymoFormatError(
            f"{path}: {size} bytes is not a whole number of {_KITTI_FORMAT_COLUMNS}-float points"
        )
    raw = np.fromfile(path, dtype="<f4").reshape(-1, _KITTI_FORMAT_COLUMNS)
    if not np.all(np.isfinite(raw[:, :5])):
        raise WaymoFormatError(f"{path}: non-finite coordinates or intensity")
    points = np.concatenate([raw[:, :3], normalise_intensity(raw[:, 3])[:, None]], axis=1)
    stamp_us = float(np.median(raw[:, 5].astype(np.float64))) if len(raw) else 0.0
    return LabelledFrame(
        frame_id=path.stem,
        points=points,
        stamp_ns=int(stamp_us * 1000),
        meta={
            "source": "waymo",
            "sensor": "waymo_top",
            "elongation": raw[:, 4].copy(),
            "timestamp_micros": raw[:, 5].astype(np.float64),
        },
    )
