"""BEV encoder ``multiscale``: 2D conv blocks at falling resolution, each upsampled back to a
common resolution and concatenated (the RPN of SECOND and PointPillars)."""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import torch
from torch import nn

from dadt_ros.models.registry import BEV_ENCODERS, ModelConfigError


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout, eps=1e-3, momentum=0.1),
        nn.ReLU(inplace=True),
    ]


class MultiScaleBev(nn.Module):
    """Block ``i`` downsamples by ``layer_strides[i]`` and runs ``layer_nums[i]`` more 3x3 convs;
    its output is upsampled by ``upsample_strides[i]`` (transposed conv) to ``upsample_filters[i]``
    channels. All upsampled maps must land on one resolution; their concatenation is ``F``."""

    def __init__(
        self,
        in_channels: int,
        layer_nums: list[int],
        layer_strides: list[int],
        num_filters: list[int],
        upsample_strides: list[int],
        upsample_filters: list[int],
    ) -> None:
        super().__init__()
        lists = (layer_nums, layer_strides, num_filters, upsample_strides, upsample_filters)
        if len({len(x) for x in lists}) != 1 or not layer_nums:
            raise ModelConfigError(
                "multiscale: layer_nums, layer_strides, num_filters, upsample_strides and "
                f"upsample_filters need one entry per block, got {lists!r}"
            )
        total, scales = 1, []
        for stride, up in zip(layer_strides, upsample_strides, strict=True):
            total *= stride
            scales.append(Fraction(total, up))
        if len(set(scales)) != 1:
            raise ModelConfigError(
                f"multiscale: blocks upsample to different resolutions (strides {scales}); "
                "choose upsample_strides so every block lands on one"
            )
        self.blocks = nn.ModuleList()
        self.upsamples = nn.ModuleList()
        previous = in_channels
        for count, stride, width, up, up_width in zip(*lists, strict=True):
            layers = _conv_bn_relu(previous, width, stride)
            for _ in range(count):
                layers += _conv_bn_relu(width, width)
            self.blocks.append(nn.Sequential(*layers))
            deblock: list[nn.Module]
            if up == 1:
                deblock = [nn.Conv2d(width, up_width, 1, bias=False)]
            else:
                deblock = [nn.ConvTranspose2d(width, up_width, up, stride=up, bias=False)]
            self.upsamples.append(
                nn.Sequential(
                    *deblock,
                    nn.BatchNorm2d(up_width, eps=1e-3, momentum=0.1),
                    nn.ReLU(inplace=True),
                )
            )
            previous = width
        #: Output cell size / input cell size; below 1 when the blocks upsample past the input.
        self.stride: Fraction = scales[0]
        self.out_channels = sum(upsample_filters)

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """The multi-scale BEV features of ``bev``, upsampled and concatenated."""
        outputs = []
        x = bev
        for block, upsample in zip(self.blocks, self.upsamples, strict=True):
            x = block(x)
            outputs.append(upsample(x))
        return torch.cat(outputs, dim=1)


@BEV_ENCODERS.register("multiscale")
def build_multiscale(in_channels: int, **options: Any) -> MultiScaleBev:
    """The ``multiscale`` BEV encoder of a model config."""
    return MultiScaleBev(in_channels, **options)
