"""Raw point files: KITTI ``.bin`` (float32 x, y, z, reflectance) and nuScenes ``.pcd.bin``."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class PointFileError(ValueError):
    """A point file that cannot be what it claims to be."""


def read_float_points(path: str | Path, columns: int) -> np.ndarray:
    """Read a headerless float32 file of ``columns`` values per point as ``(N, columns)``."""
    path = Path(path)
    raw = np.fromfile(path, dtype="<f4")
    if raw.size % columns:
        raise PointFileError(
            f"{path}: {raw.size * 4} bytes is not a whole number of {columns}-float points"
        )
    return raw.reshape(-1, columns)


def read_kitti_bin(path: str | Path) -> np.ndarray:
    """KITTI velodyne scan as float32 ``(N, 4)``: x, y, z, reflectance 0..1."""
    return read_float_points(path, 4)


def read_nuscenes_bin(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """NuScenes LIDAR_TOP scan: float32 ``(N, 4)`` with intensity scaled 0..255 -> 0..1, and ring."""
    raw = read_float_points(path, 5)
    points = raw[:, :4].copy()
    points[:, 3] /= 255.0
    return points, raw[:, 4].astype(np.int64)


def write_kitti_bin(path: str | Path, points: np.ndarray) -> None:
    """Write ``(N, >=4)`` points as a KITTI velodyne ``.bin`` (first four columns, float32)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.ascontiguousarray(np.asarray(points)[:, :4], dtype="<f4").tofile(path)
