"""Dense head ``center``: per-class centre heatmaps plus box regression at every BEV cell, and
its decoding into boxes (top-k peaks, score threshold, rotated-IoU or circle NMS)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from dadt_ros.data.frame import Detections
from dadt_ros.models.center_targets import build_targets, focal_loss, regression_loss
from dadt_ros.models.grid import BevGrid
from dadt_ros.models.nms import circle_nms, rotated_nms
from dadt_ros.models.registry import DENSE_HEADS, ModelConfigError

# CenterNet's heatmap bias: sigmoid(-2.19) ~= 0.1, so training starts from few false peaks.
HEATMAP_BIAS = -2.19
REGRESSION_OUTPUTS = {"offset": 2, "z": 1, "dims": 3, "rot": 2}


def _branch(cin: int, hidden: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, hidden, 3, padding=1, bias=False),
        nn.BatchNorm2d(hidden, eps=1e-3, momentum=0.1),
        nn.ReLU(inplace=True),
        nn.Conv2d(hidden, cout, 1),
    )


def _pointwise_fp32(hidden: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """A branch's last 1x1 conv, in fp32 even under bf16 autocast: bf16 outputs would quantise
    scores (ties hurt AP ranking) and box sizes (~0.8 % steps). Done as a matmul over the
    channels-last pixels, which CPU conv kernels handle much slower for fp32 1x1 convs."""
    batch, channels, height, width = hidden.shape
    pixels = hidden.permute(0, 2, 3, 1).reshape(-1, channels)  # a view for channels-last input
    with torch.autocast(hidden.device.type, enabled=False):
        weight = conv.weight.reshape(conv.out_channels, channels)
        bias = cast(torch.Tensor, conv.bias)  # the branches' last convs have a bias
        out = nn.functional.linear(pixels.float(), weight.float(), bias.float())
    return out.view(batch, height, width, conv.out_channels).permute(0, 3, 1, 2)


def _per_class(
    value: float | Sequence[float], class_names: tuple[str, ...], name: str
) -> list[float]:
    if np.isscalar(value):
        values = [float(cast(float, value))] * len(class_names)
    else:
        values = [float(v) for v in cast(Sequence[float], value)]
    if len(values) != len(class_names):
        raise ModelConfigError(f"center head: {name} needs one value per class {class_names}")
    return values


class CenterHead(nn.Module):
    """Shared 3x3 conv, then one small branch per output: ``heatmap`` (C), ``offset`` (2),
    ``z`` (1), ``dims`` (3, log metres) and ``rot`` (2, sin/cos of yaw), as CenterPoint does.
    ``shared_regression`` computes the four box outputs with one branch instead of four: the
    head's cost falls by more than half (its 3x3 branch convs dominate at large grids)."""

    def __init__(
        self,
        in_channels: int,
        grid: BevGrid,
        class_names: tuple[str, ...],
        shared_channels: int = 64,
        head_channels: int = 64,
        min_radius: int = 2,
        min_overlap: float = 0.1,
        heatmap_weight: float = 1.0,
        regression_weight: float = 2.0,
        top_k: int = 100,
        score_threshold: float = 0.1,
        nms: str = "rotated",
        nms_iou: float | Sequence[float] = 0.1,
        circle_radius: float | Sequence[float] = (4.0, 0.5, 1.0),
        shared_regression: bool = False,
    ) -> None:
        super().__init__()
        if nms not in ("rotated", "circle"):
            raise ModelConfigError(f"center head: nms must be 'rotated' or 'circle', got {nms!r}")
        self.grid = grid
        self.class_names = tuple(class_names)
        self.min_radius = int(min_radius)
        self.min_overlap = float(min_overlap)
        self.heatmap_weight = float(heatmap_weight)
        self.regression_weight = float(regression_weight)
        self.top_k = int(top_k)
        self.score_threshold = float(score_threshold)
        self.nms = nms
        self.nms_iou = _per_class(nms_iou, self.class_names, "nms_iou")
        self.circle_radius = _per_class(circle_radius, self.class_names, "circle_radius")
        self.shared = nn.Sequential(
            nn.Conv2d(in_channels, shared_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(shared_channels, eps=1e-3, momentum=0.1),
            nn.ReLU(inplace=True),
        )
        self.shared_regression = bool(shared_regression)
        self.branches = nn.ModuleDict(
            {"heatmap": _branch(shared_channels, head_channels, len(self.class_names))}
        )
        if self.shared_regression:
            self.branches["box"] = _branch(
                shared_channels, head_channels, sum(REGRESSION_OUTPUTS.values())
            )
        else:
            for name, width in REGRESSION_OUTPUTS.items():
                self.branches[name] = _branch(shared_channels, head_channels, width)
        heatmap_conv = cast(nn.Conv2d, cast(nn.Sequential, self.branches["heatmap"])[-1])
        nn.init.constant_(cast(torch.Tensor, heatmap_conv.bias), HEATMAP_BIAS)

    def forward(self, bev: torch.Tensor) -> dict[str, torch.Tensor]:
        """The head's maps (heatmap and box regressions) of the BEV features."""
        shared = self.shared(bev)
        out = {}
        for name, module in self.branches.items():
            branch = cast(nn.Sequential, module)
            out[name] = _pointwise_fp32(branch[:-1](shared), cast(nn.Conv2d, branch[-1]))
        if self.shared_regression:
            box = out.pop("box")
            start = 0
            for name, width in REGRESSION_OUTPUTS.items():
                out[name] = box[:, start : start + width]
                start += width
        return out

    # ------------------------------------------------------------------------------- training

    def targets(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        """The training targets of ``batch``'s boxes on the head's grid."""
        return build_targets(
            self.grid,
            len(self.class_names),
            batch["gt_boxes"],
            batch["gt_labels"],
            batch.get("ignore_boxes"),
            batch.get("ignore_classes"),
            min_radius=self.min_radius,
            min_overlap=self.min_overlap,
        )

    def loss(
        self, out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The focal heatmap loss plus the weighted box regression loss, and float logs."""
        heat = focal_loss(out["heatmap"], targets["heatmap"], targets["heatmap_weight"])
        regression = torch.cat([out[name] for name in REGRESSION_OUTPUTS], dim=1)
        parts = regression_loss(regression, targets)
        reg_total = sum(parts.values())
        total = self.heatmap_weight * heat + self.regression_weight * reg_total
        logs = {"heatmap": float(heat.detach())}
        logs.update({name: float(value.detach()) for name, value in parts.items()})
        return total, logs

    # ------------------------------------------------------------------------------- decoding

    @torch.no_grad()
    def decode(
        self, out: dict[str, torch.Tensor], score_threshold: float | None = None
    ) -> list[Detections]:
        """Detections per sample from the head's maps: heatmap peaks above the threshold
        (the head's own when None; local maxima only), boxes decoded."""
        threshold = self.score_threshold if score_threshold is None else float(score_threshold)
        heat = torch.sigmoid(out["heatmap"].float())
        batch, classes, height, width = heat.shape
        # A 3x3 max-pool keeps only local maxima: the "NMS" of heatmap peaks.
        peaks = heat * (nn.functional.max_pool2d(heat, 3, stride=1, padding=1) == heat)
        k = min(self.top_k, classes * height * width)
        scores, flat = peaks.reshape(batch, -1).topk(k)
        label = flat // (height * width)
        pixel = flat % (height * width)
        regression = torch.cat([out[name].float() for name in REGRESSION_OUTPUTS], dim=1)
        picked = regression.reshape(batch, regression.shape[1], -1).gather(
            2, pixel.unsqueeze(1).expand(-1, regression.shape[1], -1)
        )  # (B, 8, K)
        col = (pixel % width).float() + picked[:, 0]
        row = (pixel // width).float() + picked[:, 1]
        xy = self.grid.cell_to_xy(torch.stack([col, row], dim=-1))
        dims = torch.exp(picked[:, 3:6].clamp(max=5.0)).transpose(1, 2)
        yaw = torch.atan2(picked[:, 6], picked[:, 7])
        boxes = torch.cat([xy, picked[:, 2:3].transpose(1, 2), dims, yaw[..., None]], dim=-1)
        boxes_np, scores_np, labels_np = (
            boxes.cpu().double().numpy(),
            scores.cpu().double().numpy(),
            label.cpu().numpy(),
        )
        return [
            self._suppress(boxes_np[i], scores_np[i], labels_np[i], threshold) for i in range(batch)
        ]

    def _suppress(
        self, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, threshold: float
    ) -> Detections:
        keep = scores >= threshold
        boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
        chosen = []
        for c in np.unique(labels):
            members = np.nonzero(labels == c)[0]
            if self.nms == "rotated":
                kept = rotated_nms(boxes[members], scores[members], self.nms_iou[c])
            else:
                kept = circle_nms(boxes[members], scores[members], self.circle_radius[c])
            chosen.append(members[kept])
        order = np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)
        order = order[np.argsort(-scores[order], kind="stable")]
        names = np.asarray([self.class_names[c] for c in labels[order]], dtype=object)
        return Detections(boxes=boxes[order], names=names, scores=scores[order])


@DENSE_HEADS.register("center")
def build_center_head(
    in_channels: int, grid: BevGrid, class_names: tuple[str, ...], **options: Any
) -> CenterHead:
    """The ``center`` dense head of a model config."""
    return CenterHead(in_channels, grid, class_names, **options)
