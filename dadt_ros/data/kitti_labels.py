"""KITTI object and tracking label files, and their conversion to and from our LiDAR boxes.

Object label line (KITTI object devkit readme): ``type truncated occluded alpha left top right
bottom h w l x y z rotation_y [score]``: the 3D box is in rectified camera coordinates with
``(x, y, z)`` the centre of its *bottom* face, ``rotation_y`` about the camera's y (down) axis,
zero facing the camera's x (right). Tracking lines (KITTI tracking devkit) prepend ``frame
track_id``. Our boxes: :mod:`dadt_ros.boxes`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dadt_ros.boxes import as_boxes, corners_3d, wrap_angle
from dadt_ros.data.kitti_calib import DEFAULT_IMAGE_SIZE, KittiCalib, KittiFormatError

_OBJECT_COLUMNS = 15
_TRACKING_PREFIX = 2  # frame, track_id

#: KITTI object devkit (cpp/evaluate_object.cpp): per level easy, moderate, hard.
MIN_BBOX_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.30, 0.50)


@dataclass
class KittiLabels:
    """The raw columns of a KITTI label file, one entry per object line (file order)."""

    names: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    truncated: np.ndarray = field(default_factory=lambda: np.zeros(0))
    occluded: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bbox: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # left, top, right, bottom
    dimensions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # h, w, l
    location: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # bottom centre, camera
    rotation_y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    score: np.ndarray | None = None
    track_ids: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.names)

    def to_lidar_boxes(self, calib: KittiCalib) -> np.ndarray:
        """These labels as our ``(M, 7)`` LiDAR-frame boxes (see :func:`camera_to_lidar_boxes`)."""
        return camera_to_lidar_boxes(self, calib)

    def difficulty(self) -> np.ndarray:
        """KITTI difficulty per object (see :func:`kitti_difficulty`)."""
        return kitti_difficulty(self.bbox, self.occluded, self.truncated, self.names)


def _parse_rows(path: Path, prefix: int) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise KittiFormatError(f"{path}: not a text label file") from None
    rows = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        n = len(tokens) - prefix
        if n not in (_OBJECT_COLUMNS, _OBJECT_COLUMNS + 1):
            want = f"{prefix + _OBJECT_COLUMNS} or {prefix + _OBJECT_COLUMNS + 1}"
            raise KittiFormatError(f"{path}:{line_no}: {len(tokens)} columns, expected {want}")
        rows.append((line_no, tokens))
    return rows


def _labels_from_rows(path: Path, rows: list[tuple[int, list[str]]], prefix: int) -> KittiLabels:
    names, numbers, scores = [], [], []
    has_score = {len(tokens) - prefix == _OBJECT_COLUMNS + 1 for _, tokens in rows}
    if len(has_score) > 1:
        raise KittiFormatError(f"{path}: some lines have a score column and some do not")
    for line_no, tokens in rows:
        body = tokens[prefix:]
        try:
            values = [float(v) for v in body[1:]]
        except ValueError as exc:
            raise KittiFormatError(f"{path}:{line_no}: non-numeric value ({exc})") from None
        if not np.all(np.isfinite(values)):
            raise KittiFormatError(f"{path}:{line_no}: non-finite value")
        names.append(body[0])
        numbers.append(values[: _OBJECT_COLUMNS - 1])
        if len(values) == _OBJECT_COLUMNS:
            scores.append(values[-1])
    v = np.asarray(numbers, dtype=np.float64).reshape(-1, _OBJECT_COLUMNS - 1)
    return KittiLabels(
        names=np.asarray(names, dtype=object),
        truncated=v[:, 0],
        occluded=v[:, 1].astype(np.int64),
        alpha=v[:, 2],
        bbox=v[:, 3:7],
        dimensions=v[:, 7:10],
        location=v[:, 10:13],
        rotation_y=v[:, 13],
        score=np.asarray(scores, dtype=np.float64) if has_score == {True} else None,
    )


def read_label(path: str | Path) -> KittiLabels:
    """Read a KITTI object label file (15 columns, or 16 with a score).

    Raises :class:`KittiFormatError` with file and line on a wrong column count or bad number.
    """
    path = Path(path)
    return _labels_from_rows(path, _parse_rows(path, 0), 0)


def read_tracking_labels(path: str | Path) -> dict[int, KittiLabels]:
    """Read a KITTI tracking ``label_02/SSSS.txt``: labels per frame index, with ``track_ids``.

    Frames without objects are absent from the result.
    """
    path = Path(path)
    rows_by_frame: dict[int, list[tuple[int, list[str]]]] = {}
    tracks_by_frame: dict[int, list[int]] = {}
    for line_no, tokens in _parse_rows(path, _TRACKING_PREFIX):
        try:
            frame, track = int(tokens[0]), int(tokens[1])
        except ValueError:
            raise KittiFormatError(
                f"{path}:{line_no}: frame and track_id must be integers, got {tokens[:2]}"
            ) from None
        if frame < 0:
            raise KittiFormatError(f"{path}:{line_no}: negative frame index {frame}")
        rows_by_frame.setdefault(frame, []).append((line_no, tokens))
        tracks_by_frame.setdefault(frame, []).append(track)
    out = {}
    for frame in sorted(rows_by_frame):
        labels = _labels_from_rows(path, rows_by_frame[frame], _TRACKING_PREFIX)
        labels.track_ids = np.asarray(tracks_by_frame[frame], dtype=np.int64)
        out[frame] = labels
    return out


def write_label(path: str | Path, labels: KittiLabels) -> None:
    """Write ``labels`` as a KITTI object label (or result) file, with scores when present."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    for i in range(len(labels)):
        cols = [
            f"{labels.truncated[i]:.2f}",
            f"{int(labels.occluded[i])}",
            f"{labels.alpha[i]:.6f}",
            *(f"{v:.2f}" for v in labels.bbox[i]),
            *(f"{v:.6f}" for v in labels.dimensions[i]),
            *(f"{v:.6f}" for v in labels.location[i]),
            f"{labels.rotation_y[i]:.6f}",
        ]
        if labels.score is not None:
            cols.append(f"{labels.score[i]:.6f}")
        lines.append(" ".join([str(labels.names[i]), *cols]))
    path.write_text("".join(line + "\n" for line in lines))


def kitti_difficulty(
    bbox: np.ndarray, occluded: np.ndarray, truncated: np.ndarray, names: np.ndarray | None = None
) -> np.ndarray:
    """0/1/2 (easy/moderate/hard): the easiest KITTI level whose limits the object meets, else -1.

    A level needs 2D box height >= :data:`MIN_BBOX_HEIGHT`, occlusion <= :data:`MAX_OCCLUSION`
    and truncation <= :data:`MAX_TRUNCATION` (KITTI object devkit). DontCare is always -1.
    """
    bbox = np.asarray(bbox, dtype=np.float64).reshape(-1, 4)
    height = bbox[:, 3] - bbox[:, 1]
    occluded = np.asarray(occluded)
    truncated = np.asarray(truncated, dtype=np.float64)
    out = np.full(len(bbox), -1, dtype=np.int64)
    for level in (2, 1, 0):  # hardest first so the easiest satisfied level wins
        ok = (
            (height >= MIN_BBOX_HEIGHT[level])
            & (occluded <= MAX_OCCLUSION[level])
            & (truncated <= MAX_TRUNCATION[level])
        )
        out[ok] = level
    if names is not None:
        out[np.asarray(names, dtype=object) == "DontCare"] = -1
    return out


def camera_to_lidar_boxes(labels: KittiLabels, calib: KittiCalib) -> np.ndarray:
    """KITTI camera boxes -> our ``(M, 7)`` LiDAR boxes.

    The bottom centre goes through the inverse of ``R0_rect @ Tr_velo_to_cam`` and is lifted by
    ``h / 2`` along LiDAR z; ``dx, dy, dz = l, w, h``; ``yaw = -rotation_y - pi/2`` (camera y
    points down, LiDAR z up, and camera x = -LiDAR y; the few-milliradian tilt between the two
    frames is ignored, as is usual). Placeholder boxes (DontCare, negative sizes) get zero size so
    no point can fall inside them.
    """
    if len(labels) == 0:
        return np.zeros((0, 7))
    bottom = calib.cam_to_lidar(labels.location)
    h, w, length = labels.dimensions.T
    no_extent = (labels.names == "DontCare") | (labels.dimensions.min(axis=1) < 0)
    size = np.where(no_extent[:, None], 0.0, np.stack([length, w, h], axis=1))
    centre = bottom + np.stack([np.zeros_like(h), np.zeros_like(h), size[:, 2] / 2.0], axis=1)
    yaw = wrap_angle(-labels.rotation_y - np.pi / 2.0)
    return np.concatenate([centre, size, yaw[:, None]], axis=1)


def _image_boxes(boxes: np.ndarray, calib: KittiCalib, image_size: tuple[int, int]) -> np.ndarray:
    """Bounding rectangle of the 8 projected corners per box, clipped to the image; a box wholly
    behind the camera gets ``[0, 0, 0, 0]``."""
    corners = corners_3d(boxes)  # (M, 8, 3)
    cam = calib.lidar_to_cam(corners.reshape(-1, 3))
    uv = calib.project_to_image(cam, 2).reshape(-1, 8, 2)
    visible = cam[:, 2].reshape(-1, 8) > 0.0
    width, height = image_size
    lo = np.clip(uv.min(axis=1), 0.0, [width - 1.0, height - 1.0])
    hi = np.clip(uv.max(axis=1), 0.0, [width - 1.0, height - 1.0])
    out = np.concatenate([lo, hi], axis=1)
    out[~visible.any(axis=1)] = 0.0
    return out


def boxes_to_kitti_camera(
    boxes: np.ndarray,
    calib: KittiCalib,
    names: Sequence[str] | np.ndarray,
    scores: np.ndarray | None = None,
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
) -> KittiLabels:
    """Our LiDAR boxes -> KITTI camera labels (the inverse of :func:`camera_to_lidar_boxes`),
    ready for :func:`write_label` as a KITTI result file.

    ``alpha = rotation_y - atan2(x, z)`` of the camera-frame centre (KITTI's observation angle);
    the 2D box bounds the 8 corners projected with ``P2``, clipped to the image. Truncation and
    occlusion are unknown for detections and written as -1, as the devkit expects.
    """
    b = as_boxes(boxes)
    name_array = np.asarray(list(names), dtype=object)
    if len(name_array) != len(b):
        raise ValueError(f"{len(name_array)} names for {len(b)} boxes")
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(scores) != len(b):
            raise ValueError(f"{len(scores)} scores for {len(b)} boxes")
    bottom = b[:, :3] - np.stack([np.zeros(len(b)), np.zeros(len(b)), b[:, 5] / 2.0], axis=1)
    location = calib.lidar_to_cam(bottom)
    rotation_y = wrap_angle(-b[:, 6] - np.pi / 2.0)
    centre_cam = calib.lidar_to_cam(b[:, :3]) if len(b) else np.zeros((0, 3))
    alpha = wrap_angle(rotation_y - np.arctan2(centre_cam[:, 0], centre_cam[:, 2]))
    return KittiLabels(
        names=name_array,
        truncated=np.full(len(b), -1.0),
        occluded=np.full(len(b), -1, dtype=np.int64),
        alpha=alpha,
        bbox=_image_boxes(b, calib, image_size) if len(b) else np.zeros((0, 4)),
        dimensions=b[:, [5, 4, 3]],
        location=location,
        rotation_y=rotation_y,
        score=scores,
    )
