"""Vectorised voxelisation: points -> unique voxels, the point -> voxel map and mean features.

No cap on points per voxel (unlike OpenPCDet's fixed-size voxel buffers): mean features and
per-pillar max pooling are scatter reductions over the point -> voxel index, so nothing is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from dadt_ros.models.grid import VoxelGrid

#: Point feature columns after the batch index: x, y, z, intensity (0..1, normalised by readers).
POINT_FEATURES = 4


@dataclass
class Voxels:
    """``coords`` are ``(V, 4)`` int ``(batch, z, y, x)`` (spconv order); ``features`` the mean
    of each voxel's point features ``(V, 4)``; ``point_voxel`` maps each kept point to its voxel;
    ``points`` are the kept points ``(N, 5)`` (batch index first)."""

    coords: torch.Tensor
    features: torch.Tensor
    counts: torch.Tensor
    point_voxel: torch.Tensor
    points: torch.Tensor
    batch_size: int


def filter_to_range(points: torch.Tensor, point_range: tuple[float, ...]) -> torch.Tensor:
    """Points ``(N, 1 + F)`` (batch index first) inside ``[min, max)`` on x, y and z."""
    xyz = points[:, 1:4]
    lo = xyz.new_tensor(point_range[:3])
    hi = xyz.new_tensor(point_range[3:])
    keep = ((xyz >= lo) & (xyz < hi)).all(dim=1)
    return points[keep]


def voxelize(points: torch.Tensor, grid: VoxelGrid, batch_size: int) -> Voxels:
    """Voxelise ``(N, 5)`` points ``(batch, x, y, z, intensity)``; points outside the range drop."""
    points = filter_to_range(points[:, : 1 + POINT_FEATURES].float(), grid.point_range)
    nz, ny, nx = grid.shape_zyx
    origin = points.new_tensor(grid.point_range[:3])
    size = points.new_tensor(grid.voxel_size)
    ixyz = ((points[:, 1:4] - origin) / size).long()
    # Float rounding can put a point just under max into cell n; clamp keeps it on the grid.
    ix = ixyz[:, 0].clamp_(0, nx - 1)
    iy = ixyz[:, 1].clamp_(0, ny - 1)
    iz = ixyz[:, 2].clamp_(0, nz - 1)
    key = ((points[:, 0].long() * nz + iz) * ny + iy) * nx + ix
    unique_keys, point_voxel = torch.unique(key, return_inverse=True)
    num_voxels = len(unique_keys)
    counts = torch.bincount(point_voxel, minlength=num_voxels)
    sums = points.new_zeros(num_voxels, POINT_FEATURES).index_add_(0, point_voxel, points[:, 1:])
    features = sums / counts.clamp(min=1).unsqueeze(1).to(sums.dtype)
    x = unique_keys % nx
    rest = unique_keys // nx
    y = rest % ny
    rest = rest // ny
    z = rest % nz
    b = rest // nz
    coords = torch.stack([b, z, y, x], dim=1).int()
    return Voxels(coords, features, counts, point_voxel, points, batch_size)


def points_to_batch(points_list: list[Any], device: torch.device | str = "cpu") -> dict[str, Any]:
    """The detector's input batch from per-frame ``(N_i, >=4)`` arrays or tensors.

    ``batch["points"]`` is ``(sum N_i, 5)`` float32 ``(frame index, x, y, z, intensity)``.
    """
    parts = []
    for index, pts in enumerate(points_list):
        t = torch.as_tensor(pts, dtype=torch.float32)
        if t.ndim != 2 or t.shape[1] < POINT_FEATURES:
            raise ValueError(f"frame {index}: points must be (N, >=4), got {tuple(t.shape)}")
        column = torch.full((len(t), 1), float(index))
        parts.append(torch.cat([column, t[:, :POINT_FEATURES]], dim=1))
    points = torch.cat(parts) if parts else torch.zeros(0, 1 + POINT_FEATURES)
    return {"points": points.to(device), "batch_size": len(points_list)}
