"""The voxel grid the 3D encoder sees and the BEV grid of the backbone's output ``F``.

Axes follow :mod:`dadt_ros.boxes` (LiDAR frame, x forward, y left). ``F`` is ``B x C x H x W``
with rows (``H``) along y and columns (``W``) along x, as in OpenPCDet's ``spatial_features``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast, overload

import numpy as np
import torch

from dadt_ros.models.registry import ModelConfigError

Range6 = tuple[float, float, float, float, float, float]  # x, y, z min, then x, y, z max
Size3 = tuple[float, float, float]


def _grid_cells(extent: float, size: float, axis: str) -> int:
    cells = extent / size
    if size <= 0 or extent <= 0 or abs(cells - round(cells)) > 1e-4:
        raise ModelConfigError(
            f"point range extent {extent:g} m along {axis} is not a whole number of {size:g} m voxels"
        )
    return round(cells)


@dataclass(frozen=True)
class VoxelGrid:
    """``point_range`` is ``(x_min, y_min, z_min, x_max, y_max, z_max)`` in metres."""

    point_range: Range6
    voxel_size: Size3

    def __post_init__(self) -> None:
        if len(self.point_range) != 6 or len(self.voxel_size) != 3:
            raise ModelConfigError(
                f"point_range needs 6 numbers and voxel_size 3, got {self.point_range!r}, "
                f"{self.voxel_size!r}"
            )
        lo, hi = np.asarray(self.point_range[:3], float), np.asarray(self.point_range[3:], float)
        if np.any(hi <= lo):
            raise ModelConfigError(f"point_range {self.point_range!r} has max <= min on some axis")
        _ = self.shape_zyx  # raises when the range is not a whole number of voxels

    @classmethod
    def from_config(cls, point_range: list[float], voxel_size: list[float]) -> VoxelGrid:
        """The grid of a model config's ``point_range`` and ``voxel_size``."""
        # The lengths are checked by __post_init__, whatever the config holds.
        return cls(
            cast(Range6, tuple(float(v) for v in point_range)),
            cast(Size3, tuple(float(v) for v in voxel_size)),
        )

    @property
    def shape_zyx(self) -> tuple[int, int, int]:
        """Voxels along (z, y, x): the order of spconv's ``spatial_shape``."""
        r, v = self.point_range, self.voxel_size
        return (
            _grid_cells(r[5] - r[2], v[2], "z"),
            _grid_cells(r[4] - r[1], v[1], "y"),
            _grid_cells(r[3] - r[0], v[0], "x"),
        )

    def bev(self, stride: int) -> BevGrid:
        """The BEV grid at ``stride`` (``ModelConfigError`` unless it divides the grid)."""
        _, ny, nx = self.shape_zyx
        if ny % stride or nx % stride:
            raise ModelConfigError(
                f"grid {ny} x {nx} cells is not divisible by BEV stride {stride}"
            )
        return BevGrid(
            point_range=self.point_range,
            cell_size=(self.voxel_size[0] * stride, self.voxel_size[1] * stride),
            height=ny // stride,
            width=nx // stride,
        )


@dataclass(frozen=True)
class BevGrid:
    """Where BEV feature cell ``F[:, :, row, col]`` lies: ``cell_size`` is metres per cell in
    (x, y); cell ``(row, col)`` covers ``x_min + col * cell_x`` to ``x_min + (col + 1) * cell_x``
    and likewise ``y`` for ``row``."""

    point_range: Range6
    cell_size: tuple[float, float]
    height: int
    width: int

    @overload
    def xy_to_cell(self, xy: torch.Tensor) -> torch.Tensor: ...
    @overload
    def xy_to_cell(self, xy: np.ndarray) -> np.ndarray: ...
    def xy_to_cell(self, xy: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Continuous ``(col, row)`` for LiDAR ``(x, y)`` in ``(..., 2)``; ``floor`` gives the cell."""
        if isinstance(xy, torch.Tensor):
            origin = xy.new_tensor(self.point_range[:2])
            size = xy.new_tensor(self.cell_size)
            return (xy[..., :2] - origin) / size
        array = np.asarray(xy, dtype=np.float64)
        return (array[..., :2] - np.asarray(self.point_range[:2])) / np.asarray(self.cell_size)

    @overload
    def cell_to_xy(self, col_row: torch.Tensor) -> torch.Tensor: ...
    @overload
    def cell_to_xy(self, col_row: np.ndarray) -> np.ndarray: ...
    def cell_to_xy(self, col_row: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Inverse of :meth:`xy_to_cell`; pass ``index + 0.5`` for a cell's centre."""
        if isinstance(col_row, torch.Tensor):
            origin = col_row.new_tensor(self.point_range[:2])
            size = col_row.new_tensor(self.cell_size)
            return col_row[..., :2] * size + origin
        array = np.asarray(col_row, dtype=np.float64)
        return array[..., :2] * np.asarray(self.cell_size) + np.asarray(self.point_range[:2])
