"""Read a scan for the beam commands: KITTI ``.bin`` or nuScenes ``.pcd.bin`` (with rings)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dadt_ros.data.pointfiles import read_kitti_bin, read_nuscenes_bin

FORMATS = ("kitti", "nuscenes")


def guess_format(path: str | Path) -> str:
    """NuScenes for ``*.pcd.bin`` (their LIDAR_TOP naming), KITTI otherwise."""
    return "nuscenes" if Path(path).name.endswith(".pcd.bin") else "kitti"


def read_scan(
    path: str | Path, fmt: str | None = None
) -> tuple[np.ndarray, np.ndarray | None, str]:
    """Points ``(N, 4)``, the true ring per point (nuScenes) or None, and the format used."""
    fmt = fmt or guess_format(path)
    if fmt == "nuscenes":
        points, ring = read_nuscenes_bin(path)
        return points, ring, fmt
    if fmt == "kitti":
        return read_kitti_bin(path), None, fmt
    raise ValueError(f"unknown point file format {fmt!r} (expected one of {FORMATS})")
