"""3D encoders: points -> a dense BEV map ``B x C x H x W`` (channels-last memory).

Each has ``forward(batch)`` (voxelise, then :meth:`encode`), ``bev_stride`` (BEV cell / voxel)
and ``out_channels``.

``second``: mean voxel features through spconv submanifold / strided sparse 3D convolutions, then
z folded into channels (Yan et al., "SECOND: Sparsely Embedded Convolutional Detection", Sensors
2018). ``pillars``: a per-point linear layer max-pooled per pillar and scattered to the BEV canvas
(Lang et al., "PointPillars", CVPR 2019).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from dadt_ros.models.grid import VoxelGrid
from dadt_ros.models.registry import ENCODERS_3D, ModelConfigError
from dadt_ros.models.spconv_compat import import_spconv
from dadt_ros.models.voxelize import POINT_FEATURES, Voxels, voxelize


def _sparse_layer(spconv: Any, conv: nn.Module, channels: int) -> nn.Module:
    # BN eps 1e-3 as in OpenPCDet; momentum 0.1 (not its 0.01) so running statistics settle within
    # the few hundred steps of few-shot fine-tuning.
    return spconv.SparseSequential(
        conv, nn.BatchNorm1d(channels, eps=1e-3, momentum=0.1), nn.ReLU(inplace=True)
    )


def _conv_out_size(size: int, kernel: int, stride: int, padding: int) -> int:
    return (size + 2 * padding - kernel) // stride + 1


class SecondEncoder(nn.Module):
    """Sparse 3D convolution stages; stage ``i`` downsamples by ``strides[i]`` (x, y and z) with a
    strided sparse conv, then runs ``blocks[i]`` submanifold convs. A last strided conv along z
    shrinks height before z is folded into channels."""

    def __init__(
        self,
        grid: VoxelGrid,
        channels: list[int],
        strides: list[int],
        blocks: list[int],
        out_channels: int,
        out_z_stride: int = 2,
    ) -> None:
        super().__init__()
        spconv = import_spconv()

        if not len(channels) == len(strides) == len(blocks) or not channels:
            raise ModelConfigError(
                f"second: channels, strides and blocks need one entry per stage, got "
                f"{channels!r}, {strides!r}, {blocks!r}"
            )
        self.grid = grid
        size_z, size_y, size_x = grid.shape_zyx
        layers: list[nn.Module] = [
            _sparse_layer(
                spconv,
                spconv.SubMConv3d(
                    POINT_FEATURES, channels[0], 3, padding=1, bias=False, indice_key="subm0"
                ),
                channels[0],
            )
        ]
        previous = channels[0]
        stride_total = 1
        for stage, (stage_channels, stride, count) in enumerate(
            zip(channels, strides, blocks, strict=True)
        ):
            if stride > 1:
                layers.append(
                    _sparse_layer(
                        spconv,
                        spconv.SparseConv3d(
                            previous, stage_channels, 3, stride=stride, padding=1, bias=False
                        ),
                        stage_channels,
                    )
                )
                size_z = _conv_out_size(size_z, 3, stride, 1)
                size_y = _conv_out_size(size_y, 3, stride, 1)
                size_x = _conv_out_size(size_x, 3, stride, 1)
                stride_total *= stride
                previous = stage_channels
            for _ in range(count):
                layers.append(
                    _sparse_layer(
                        spconv,
                        spconv.SubMConv3d(
                            previous,
                            stage_channels,
                            3,
                            padding=1,
                            bias=False,
                            indice_key=f"subm{stage}",
                        ),
                        stage_channels,
                    )
                )
                previous = stage_channels
        layers.append(
            _sparse_layer(
                spconv,
                spconv.SparseConv3d(
                    previous, out_channels, (3, 1, 1), stride=(out_z_stride, 1, 1), bias=False
                ),
                out_channels,
            )
        )
        size_z = _conv_out_size(size_z, 3, out_z_stride, 0)
        if size_z < 1:
            raise ModelConfigError("second: the z range is too short for its strides")
        self.net = spconv.SparseSequential(*layers)
        self.bev_stride = stride_total
        self.out_shape = (size_z, size_y, size_x)
        self.out_channels = out_channels * size_z

    def forward(self, batch: dict[str, Any]) -> torch.Tensor:
        """The BEV features of ``batch``'s points (voxelized, then encoded)."""
        return self.encode(voxelize(batch["points"], self.grid, batch["batch_size"]))

    def encode(self, voxels: Voxels) -> torch.Tensor:
        """The sparse 3D convolutions over the voxels, flattened to a BEV canvas."""
        spconv = import_spconv()
        x = spconv.SparseConvTensor(
            voxels.features, voxels.coords, list(self.grid.shape_zyx), voxels.batch_size
        )
        for layer in self.net:
            if len(x.features) == 0:
                # spconv fails on an empty tensor (an empty cloud, or a lone voxel that a z
                # stride skips); the dense result of no voxels is all zeros anyway.
                _, height, width = self.out_shape
                zeros = voxels.features.new_zeros(
                    voxels.batch_size, height, width, self.out_channels
                )
                return zeros.permute(0, 3, 1, 2)
            x = layer(x)
        return self._to_bev(x.features, x.indices.long(), x.spatial_shape, voxels.batch_size)

    def _to_bev(
        self, features: torch.Tensor, indices: torch.Tensor, shape: list[int], batch_size: int
    ) -> torch.Tensor:
        depth, height, width = (int(s) for s in shape)
        channels = features.shape[1]
        # Canvas laid out (B, H, W, D, C): folding D*C and permuting gives channels-last BEV for free.
        b, z, y, x = indices.unbind(1)
        flat = ((b * height + y) * width + x) * depth + z
        canvas = features.new_zeros(batch_size * height * width * depth, channels)
        canvas = canvas.index_copy(0, flat, features)
        return canvas.view(batch_size, height, width, depth * channels).permute(0, 3, 1, 2)


class PillarEncoder(nn.Module):
    """One voxel per BEV cell over the full z range; per-point features (x, y, z, intensity,
    offsets to the pillar's mean and to its centre) through a linear layer, max-pooled."""

    def __init__(self, grid: VoxelGrid, channels: int = 64) -> None:
        super().__init__()
        depth, _, _ = grid.shape_zyx
        if depth != 1:
            raise ModelConfigError(
                f"pillars: voxel_size z must span the whole z range (one voxel high), got {depth} voxels"
            )
        self.grid = grid
        self.linear = nn.Linear(POINT_FEATURES + 5, channels, bias=False)
        self.norm = nn.BatchNorm1d(channels, eps=1e-3, momentum=0.1)
        self.bev_stride = 1
        self.out_channels = channels

    def forward(self, batch: dict[str, Any]) -> torch.Tensor:
        """The BEV features of ``batch``'s points (voxelized, then encoded)."""
        return self.encode(voxelize(batch["points"], self.grid, batch["batch_size"]))

    def encode(self, voxels: Voxels) -> torch.Tensor:
        """Each pillar's points through the point network, max-pooled and scattered to a
        BEV canvas."""
        points, index = voxels.points, voxels.point_voxel
        xyz = points[:, 1:4]
        coords = voxels.coords.long()
        size = xyz.new_tensor(self.grid.voxel_size[:2])
        origin = xyz.new_tensor(self.grid.point_range[:2])
        centre = (coords[:, [3, 2]].to(xyz.dtype) + 0.5) * size + origin
        per_point = torch.cat(
            [points[:, 1:], xyz - voxels.features[index, :3], xyz[:, :2] - centre[index]], dim=1
        )
        hidden = torch.relu(self.norm(self.linear(per_point)))
        pooled = hidden.new_zeros(len(coords), hidden.shape[1]).scatter_reduce(
            0, index.unsqueeze(1).expand_as(hidden), hidden, reduce="amax", include_self=True
        )
        _, height, width = self.grid.shape_zyx
        channels = pooled.shape[1]
        batch_size = voxels.batch_size
        flat = (coords[:, 0] * height + coords[:, 2]) * width + coords[:, 3]
        canvas = pooled.new_zeros(batch_size * height * width, channels).index_copy(0, flat, pooled)
        return canvas.view(batch_size, height, width, channels).permute(0, 3, 1, 2)


@ENCODERS_3D.register("second")
def build_second(grid: VoxelGrid, **options: Any) -> SecondEncoder:
    """The ``second`` 3D encoder of a model config."""
    return SecondEncoder(grid, **options)


@ENCODERS_3D.register("pillars")
def build_pillars(grid: VoxelGrid, **options: Any) -> PillarEncoder:
    """The ``pillars`` 3D encoder of a model config."""
    return PillarEncoder(grid, **options)
