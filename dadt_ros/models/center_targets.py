"""CenterPoint-style training targets on the BEV grid (Yin et al., "Center-based 3D Object
Detection and Tracking", CVPR 2021; heatmaps after Zhou et al., "Objects as Points", 2019).

Per class a heatmap holds a gaussian at each object's centre cell (peak exactly 1); the regression
targets at that cell are the sub-cell offset, centre z, log dimensions and sin/cos of yaw.
"""

from __future__ import annotations

from typing import cast

import torch

from dadt_ros.models.grid import BevGrid

#: Regression channels, in order: offset (2), z (1), log dims (3), sin/cos yaw (2).
REGRESSION_SLICES: dict[str, slice] = {
    "offset": slice(0, 2),
    "z": slice(2, 3),
    "dims": slice(3, 6),
    "rot": slice(6, 8),
}


def gaussian_radius(length: torch.Tensor, width: torch.Tensor, min_overlap: float) -> torch.Tensor:
    """Largest centre shift (cells) keeping IoU >= ``min_overlap`` with the true box: the smallest
    of CornerNet's three corner-displacement cases (Law & Deng, ECCV 2018), as CenterNet uses it."""
    o = min_overlap
    total, area = length + width, length * width
    r1 = (total + torch.sqrt(total**2 - 4 * area * (1 - o) / (1 + o))) / 2
    r2 = (2 * total + torch.sqrt((2 * total) ** 2 - 16 * (1 - o) * area)) / 2
    r3 = (-2 * o * total + torch.sqrt((2 * o * total) ** 2 - 16 * o * (o - 1) * area)) / 2
    return torch.minimum(torch.minimum(r1, r2), r3)


def _footprint_mask(grid: BevGrid, boxes: torch.Tensor, margin: float) -> torch.Tensor:
    """``(B, K, H*W)``: cell centres inside each box's BEV footprint grown by ``margin`` m."""
    device = boxes.device
    cols = (torch.arange(grid.width, device=device, dtype=torch.float32) + 0.5) * grid.cell_size[0]
    rows = (torch.arange(grid.height, device=device, dtype=torch.float32) + 0.5) * grid.cell_size[1]
    cx = (cols + grid.point_range[0]).repeat(grid.height)
    cy = (rows + grid.point_range[1]).repeat_interleave(grid.width)
    dx = cx[None, None] - boxes[..., 0:1]
    dy = cy[None, None] - boxes[..., 1:2]
    cos, sin = torch.cos(boxes[..., 6:7]), torch.sin(boxes[..., 6:7])
    local_x = dx * cos + dy * sin
    local_y = -dx * sin + dy * cos
    return (local_x.abs() <= boxes[..., 3:4] / 2 + margin) & (
        local_y.abs() <= boxes[..., 4:5] / 2 + margin
    )


def build_targets(
    grid: BevGrid,
    num_classes: int,
    gt_boxes: torch.Tensor,
    gt_labels: torch.Tensor,
    ignore_boxes: torch.Tensor | None = None,
    ignore_classes: torch.Tensor | None = None,
    *,
    min_radius: int = 2,
    min_overlap: float = 0.1,
) -> dict[str, torch.Tensor]:
    """Targets for a batch. ``gt_boxes`` ``(B, M, 7)``, ``gt_labels`` ``(B, M)`` class index or -1
    (padding). ``ignore_boxes`` ``(B, K, 7)`` with ``ignore_classes`` ``(B, K, C)`` bool mark
    regions where the heatmap loss of the flagged classes is switched off (e.g. Van for Car),
    except close to a real object of that class.

    Returns ``heatmap`` and ``heatmap_weight`` ``(B, C, H, W)``, ``index`` ``(B, M)`` (flat
    centre cell), ``positive`` ``(B, M)`` bool and ``regression`` ``(B, M, 8)``.
    """
    device = gt_boxes.device
    batch, _count = gt_labels.shape
    height, width = grid.height, grid.width
    boxes = gt_boxes.float()
    centre = grid.xy_to_cell(boxes[..., :2])
    cell = torch.floor(centre).long()
    inside = (
        (cell[..., 0] >= 0) & (cell[..., 0] < width) & (cell[..., 1] >= 0) & (cell[..., 1] < height)
    )
    positive = (gt_labels >= 0) & (gt_labels < num_classes) & inside & (boxes[..., 3:6] > 0).all(-1)
    cell = torch.where(positive[..., None], cell, torch.zeros_like(cell))
    index = cell[..., 1] * width + cell[..., 0]

    length = boxes[..., 3] / grid.cell_size[0]
    breadth = boxes[..., 4] / grid.cell_size[1]
    radius = gaussian_radius(length.clamp(min=1e-3), breadth.clamp(min=1e-3), min_overlap)
    radius = torch.clamp(radius.floor().long(), min=min_radius)
    radius = torch.where(positive, radius, torch.zeros_like(radius))

    heatmap = torch.zeros(batch * num_classes * height * width, device=device)
    if positive.any():
        b_idx, m_idx = torch.nonzero(positive, as_tuple=True)
        r = radius[b_idx, m_idx]
        span = int(r.max())
        steps = torch.arange(-span, span + 1, device=device)
        dy, dx = torch.meshgrid(steps, steps, indexing="ij")
        dx, dy = dx.reshape(1, -1), dy.reshape(1, -1)
        sigma = (2 * r.float() + 1) / 6
        value = torch.exp(-(dx**2 + dy**2).float() / (2 * sigma[:, None] ** 2))
        col = cell[b_idx, m_idx, 0][:, None] + dx
        row = cell[b_idx, m_idx, 1][:, None] + dy
        within = (dx.abs() <= r[:, None]) & (dy.abs() <= r[:, None])
        within &= (col >= 0) & (col < width) & (row >= 0) & (row < height)
        label = gt_labels[b_idx, m_idx]
        flat = ((b_idx * num_classes + label)[:, None] * height + row) * width + col
        heatmap.scatter_reduce_(0, flat[within], value[within], reduce="amax", include_self=True)
    heatmap = heatmap.view(batch, num_classes, height, width)

    weight = torch.ones_like(heatmap)
    if ignore_boxes is not None and ignore_boxes.shape[1] > 0:
        flags = cast(torch.Tensor, ignore_classes).bool() & (ignore_boxes[..., 3:5] > 0).all(
            -1, keepdim=True
        )
        covered = _footprint_mask(grid, ignore_boxes.float(), margin=0.5 * max(grid.cell_size))
        # (B, C, H*W): a cell is ignored for class c when any box flagged for c covers it.
        ignored = torch.einsum("bkc,bkn->bcn", flags.float(), covered.float()) > 0
        ignored = ignored.view_as(heatmap) & (heatmap == 0)
        weight = torch.where(ignored, torch.zeros_like(weight), weight)

    regression = torch.cat(
        [
            centre - cell.float(),
            boxes[..., 2:3],
            torch.log(boxes[..., 3:6].clamp(min=1e-3)),
            torch.sin(boxes[..., 6:7]),
            torch.cos(boxes[..., 6:7]),
        ],
        dim=-1,
    )
    return {
        "heatmap": heatmap,
        "heatmap_weight": weight,
        "index": index,
        "positive": positive,
        "regression": regression * positive[..., None],
    }


def focal_loss(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), normalised by the positives."""
    logits = logits.float()
    prob = torch.sigmoid(logits)
    positive = target == 1
    pos_term = torch.nn.functional.logsigmoid(logits) * (1 - prob) ** 2
    neg_term = torch.nn.functional.logsigmoid(-logits) * prob**2 * (1 - target) ** 4
    loss = -torch.where(positive, pos_term, neg_term) * weight
    return loss.sum() / positive.sum().clamp(min=1)


def regression_loss(
    prediction: torch.Tensor, targets: dict[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """L1 on positives per regression group; ``prediction`` is ``(B, 8, H, W)``."""
    batch, channels = prediction.shape[:2]
    flat = prediction.float().reshape(batch, channels, -1)
    index = targets["index"].unsqueeze(1).expand(-1, channels, -1)
    picked = flat.gather(2, index).transpose(1, 2)  # (B, M, 8)
    mask = targets["positive"].unsqueeze(-1).float()
    error = (picked - targets["regression"]).abs() * mask
    normaliser = mask.sum().clamp(min=1)
    return {name: error[..., part].sum() / normaliser for name, part in REGRESSION_SLICES.items()}
