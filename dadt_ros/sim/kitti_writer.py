"""Write simulated frames in the KITTI object layout, so one reader serves real and simulated data.

Layout under ``root``::

    ImageSets/<split>.txt            frame ids, one a line
    training/velodyne/NNNNNN.bin     float32 x, y, z, intensity (normalised 0..1)
    training/label_2/NNNNNN.txt      KITTI label lines (camera frame, see below)
    training/calib/NNNNNN.txt        P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo
    training/sim_meta/NNNNNN.json    per label: difficulty, num_points, occlusion, truncation;
                                     sensor profile name, seed, location shift, mount height
    training/sim_ring/NNNNNN.bin     uint8 beam index per point (0 = lowest beam)

The camera is KITTI-like but idealised: ``Tr_velo_to_cam`` is the pure axis swap
``cam_x = -lidar_y, cam_y = -lidar_z, cam_z = lidar_x`` (camera at the LiDAR origin),
``R0_rect = I`` and ``P2 = K [I | 0]`` with KITTI's intrinsics (f = 721.5377, cx = 609.5593,
cy = 172.854, 1242 x 375 image; KITTI object calib files). Label lines follow the KITTI object
devkit readme: ``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y`` with the
*bottom* centre in camera coordinates, ``h, w, l = dz, dy, dx``, ``rotation_y = -yaw - pi/2``
and ``alpha = rotation_y - atan2(x, z)``. Every labelled object gets a line, also outside the
image (a 360-degree LiDAR sees them): its 2D box is the projection of the corners in front of the
camera clipped to the image, or ``0 0 0 0`` when the box centre is behind the camera or the
projection misses the image. 3D values carry 6 decimals (KITTI's own files use 2): ``num_points``
in ``sim_meta`` counts points in the unrounded boxes, so a reader that recounts from the label file
may differ by a point where one sits within a micrometre of a face.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from dadt_ros.boxes import corners_3d, wrap_angle
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.pointfiles import write_kitti_bin

FOCAL, CENTER_U, CENTER_V = 721.5377, 609.5593, 172.854
IMAGE_SIZE = (1242, 375)
#: KITTI's stereo baseline (0.54 m), for the right-hand cameras P1 and P3.
BASELINE_M = 0.54
#: cam = VELO_TO_CAM @ [x y z 1] (the axis swap above).
VELO_TO_CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
#: KITTI-like IMU pose in the LiDAR frame (0.81 m behind, 0.32 m left, 0.80 m below).
IMU_TO_VELO = np.array([[1.0, 0.0, 0.0, -0.81], [0.0, 1.0, 0.0, 0.32], [0.0, 0.0, 1.0, -0.80]])
MIN_DEPTH = 0.1


def calib_matrices() -> dict[str, np.ndarray]:
    """The calibration written for every simulated frame, KITTI key -> matrix."""
    k = np.array([[FOCAL, 0.0, CENTER_U], [0.0, FOCAL, CENTER_V], [0.0, 0.0, 1.0]])
    left = np.concatenate([k, np.zeros((3, 1))], 1)
    right = left.copy()
    right[0, 3] = -FOCAL * BASELINE_M
    return {
        "P0": left,
        "P1": right,
        "P2": left.copy(),
        "P3": right.copy(),
        "R0_rect": np.eye(3),
        "Tr_velo_to_cam": VELO_TO_CAM.copy(),
        "Tr_imu_to_velo": IMU_TO_VELO.copy(),
    }


def calib_text() -> str:
    """The ``calib/NNNNNN.txt`` text of every simulated frame (one fixed camera)."""
    return "".join(
        f"{key}: " + " ".join(f"{v:.12e}" for v in matrix.ravel()) + "\n"
        for key, matrix in calib_matrices().items()
    )


def lidar_to_camera(points: np.ndarray) -> np.ndarray:
    """LiDAR ``(N, 3)`` -> camera ``(N, 3)`` under the axis swap."""
    p = np.asarray(points, dtype=np.float64)
    return np.stack([-p[:, 1], -p[:, 2], p[:, 0]], -1)


def image_boxes(boxes: np.ndarray) -> np.ndarray:
    """2D boxes ``(M, 4)`` x1, y1, x2, y2 in camera 2 (see the module docstring for zeros)."""
    out = np.zeros((len(boxes), 4))
    if len(boxes) == 0:
        return out
    corners = lidar_to_camera(corners_3d(boxes).reshape(-1, 3)).reshape(-1, 8, 3)
    centre_depth = np.asarray(boxes)[:, 0]
    width, height = IMAGE_SIZE
    for i, cam in enumerate(corners):
        front = cam[cam[:, 2] >= MIN_DEPTH]
        if centre_depth[i] <= 0 or len(front) == 0:
            continue
        u = FOCAL * front[:, 0] / front[:, 2] + CENTER_U
        v = FOCAL * front[:, 1] / front[:, 2] + CENTER_V
        box = np.array([np.clip(u.min(), 0, width - 1), np.clip(v.min(), 0, height - 1),
                        np.clip(u.max(), 0, width - 1), np.clip(v.max(), 0, height - 1)])  # fmt: skip
        if box[2] > box[0] and box[3] > box[1]:
            out[i] = box
    return out


def label_lines(frame: LabelledFrame) -> list[str]:
    """KITTI object label lines of ``frame``'s boxes, in box order."""
    b = frame.boxes
    n = len(b)
    bottom = b[:, :3].copy()
    bottom[:, 2] -= b[:, 5] / 2.0
    location = lidar_to_camera(bottom)
    rotation_y = wrap_angle(-b[:, 6] - np.pi / 2.0)
    centre = lidar_to_camera(b[:, :3])
    alpha = wrap_angle(rotation_y - np.arctan2(centre[:, 0], centre[:, 2]))
    truncation = (
        np.zeros(n) if frame.truncation is None else np.asarray(frame.truncation, dtype=float)
    )
    occlusion = np.zeros(n, dtype=int) if frame.occlusion is None else np.asarray(frame.occlusion)
    box2d = image_boxes(b)
    lines = []
    for i in range(n):
        h, w, length = b[i, 5], b[i, 4], b[i, 3]
        x, y, z = location[i]
        lines.append(
            f"{frame.names[i]} {truncation[i]:.2f} {int(occlusion[i])} {alpha[i]:.6f} "
            + " ".join(f"{v:.2f}" for v in box2d[i])
            + f" {h:.6f} {w:.6f} {length:.6f} {x:.6f} {y:.6f} {z:.6f} {rotation_y[i]:.6f}"
        )
    return lines


def _as_list(values: np.ndarray | None, n: int, kind: type) -> list:
    return [kind(0)] * n if values is None else [kind(v) for v in np.asarray(values)]


def sim_meta(frame: LabelledFrame) -> dict:
    """The ``sim_meta`` JSON record of ``frame`` (per-label lists follow the label lines)."""
    n = len(frame.boxes)
    meta = {
        k: v for k, v in frame.meta.items() if isinstance(v, (str, int, float, bool, type(None)))
    }
    meta.update(
        frame_id=frame.frame_id,
        stamp_ns=int(frame.stamp_ns),
        names=[str(v) for v in frame.names],
        difficulty=_as_list(frame.difficulty, n, int),
        num_points=_as_list(frame.num_points, n, int),
        occlusion=_as_list(frame.occlusion, n, int),
        truncation=_as_list(frame.truncation, n, float),
    )
    return meta


class KittiWriter:
    """Writes frames as ``NNNNNN`` files (counting from ``start_index``) under ``root``; on
    :meth:`close` (or leaving the ``with`` block) lists their ids in ``ImageSets/<split>.txt``,
    keeping ids already listed there."""

    def __init__(self, root: str | Path, split: str = "train", start_index: int = 0) -> None:
        self.root = Path(root)
        self.training = self.root / "training"
        self.split = split
        self.next_index = int(start_index)
        self.written: list[str] = []
        self._calib = calib_text()
        for sub in ("velodyne", "label_2", "calib", "sim_meta", "sim_ring"):
            (self.training / sub).mkdir(parents=True, exist_ok=True)

    def write(self, frame: LabelledFrame) -> str:
        """Write one frame; returns its KITTI id."""
        frame_id = f"{self.next_index:06d}"
        write_kitti_bin(self.training / "velodyne" / f"{frame_id}.bin", frame.points)
        lines = label_lines(frame)
        (self.training / "label_2" / f"{frame_id}.txt").write_text(
            "".join(line + "\n" for line in lines)
        )
        (self.training / "calib" / f"{frame_id}.txt").write_text(self._calib)
        (self.training / "sim_meta" / f"{frame_id}.json").write_text(
            json.dumps(sim_meta(frame), indent=1)
        )
        if frame.ring is not None:
            np.asarray(frame.ring, dtype=np.uint8).tofile(
                self.training / "sim_ring" / f"{frame_id}.bin"
            )
        self.written.append(frame_id)
        self.next_index += 1
        return frame_id

    def close(self) -> Path:
        """Write the split file (adding to one already there) and return the root."""
        split_file = self.root / "ImageSets" / f"{self.split}.txt"
        split_file.parent.mkdir(parents=True, exist_ok=True)
        existing = split_file.read_text().split() if split_file.is_file() else []
        ids = sorted(set(existing) | set(self.written))
        split_file.write_text("".join(i + "\n" for i in ids))
        return split_file

    def __enter__(self) -> KittiWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_kitti(
    frames: Iterable[LabelledFrame], root: str | Path, split: str = "train"
) -> list[str]:
    """Write all ``frames`` under ``root`` (see the module docstring); returns their ids."""
    with KittiWriter(root, split) as writer:
        for frame in frames:
            writer.write(frame)
    return writer.written
