"""The two BEV regularisers of DADT (paper eqs. 2-5) and the object-feature pooling they share.

Shapes: BEV maps are ``(B, C, H, W)`` with row index along +y and column index along +x of the
LiDAR frame; a cell ``(iy, ix)`` covers ``x in [x0 + ix*dx, x0 + (ix+1)*dx)`` and likewise in y.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class BevGeometry:
    """Where a BEV map lies in the LiDAR frame: lower corner and cell size, metres."""

    x_min: float
    y_min: float
    cell_x: float
    cell_y: float


@dataclass
class ObjectFeatures:
    """Pooled BEV features of the ground-truth objects of a batch, in one flat list."""

    features: torch.Tensor  # (N, C)
    batch_index: torch.Tensor  # (N,) long: frame of each object
    class_index: torch.Tensor  # (N,) long: class of each object


def box_cell_weights(
    boxes: torch.Tensor, height: int, width: int, geometry: BevGeometry
) -> torch.Tensor:
    """``(M, H*W)`` weights that average the BEV cells whose centres lie in each rotated box.

    A box smaller than a cell (a pedestrian at a coarse grid) may hold no cell centre; it then
    takes the cell under its centre, so every object gets a feature.
    """
    device, dtype = boxes.device, torch.float32
    xs = geometry.x_min + (torch.arange(width, device=device, dtype=dtype) + 0.5) * geometry.cell_x
    ys = geometry.y_min + (torch.arange(height, device=device, dtype=dtype) + 0.5) * geometry.cell_y
    cy, cx = torch.meshgrid(ys, xs, indexing="ij")
    cells = torch.stack([cx.reshape(-1), cy.reshape(-1)], -1)  # (HW, 2)
    b = boxes.to(dtype)
    d = cells[None] - b[:, None, :2]  # (M, HW, 2)
    cos, sin = torch.cos(b[:, 6:7]), torch.sin(b[:, 6:7])
    along = d[..., 0] * cos + d[..., 1] * sin
    across = -d[..., 0] * sin + d[..., 1] * cos
    inside = (along.abs() <= b[:, 3:4] / 2) & (across.abs() <= b[:, 4:5] / 2)
    ix = ((b[:, 0] - geometry.x_min) / geometry.cell_x).floor().long().clamp(0, width - 1)
    iy = ((b[:, 1] - geometry.y_min) / geometry.cell_y).floor().long().clamp(0, height - 1)
    empty = ~inside.any(1)
    if empty.any():
        rows = torch.nonzero(empty).squeeze(1)
        inside[rows, iy[rows] * width + ix[rows]] = True
    weights = inside.to(dtype)
    return weights / weights.sum(1, keepdim=True)


def frame_cell_weights(
    boxes: list[torch.Tensor], height: int, width: int, geometry: BevGeometry
) -> list[torch.Tensor | None]:
    """:func:`box_cell_weights` of every frame (None for a frame without boxes); teacher and
    student maps share one grid, so DADT computes these once per batch."""
    return [
        box_cell_weights(frame_boxes, height, width, geometry) if len(frame_boxes) else None
        for frame_boxes in boxes
    ]


def pool_object_features(
    bev: torch.Tensor,
    boxes: list[torch.Tensor],
    classes: list[torch.Tensor],
    geometry: BevGeometry,
    cell_weights: list[torch.Tensor | None] | None = None,
) -> ObjectFeatures:
    """Object BEV features ``z_i``: the mean of ``bev`` over the cells inside each GT box
    (``cell_weights``: :func:`frame_cell_weights` of these boxes, computed here when None)."""
    _, channels, height, width = bev.shape
    if cell_weights is None:
        cell_weights = frame_cell_weights(boxes, height, width, geometry)
    feats, batch_idx, class_idx = [], [], []
    for b, (frame_boxes, frame_classes) in enumerate(zip(boxes, classes, strict=True)):
        if len(frame_boxes) == 0:
            continue
        weights = cell_weights[b].to(bev.dtype)
        feats.append(weights @ bev[b].reshape(channels, -1).T)
        batch_idx.append(torch.full((len(frame_boxes),), b, dtype=torch.long, device=bev.device))
        class_idx.append(frame_classes.to(device=bev.device, dtype=torch.long))
    if not feats:
        empty = torch.zeros(0, dtype=torch.long, device=bev.device)
        return ObjectFeatures(bev.new_zeros(0, channels), empty, empty)
    return ObjectFeatures(torch.cat(feats), torch.cat(batch_idx), torch.cat(class_idx))


def object_similarity_loss(teacher: ObjectFeatures, student: ObjectFeatures) -> torch.Tensor:
    """L_o (eq. 2): per class, the mean L2 distance between teacher and student object features,
    summed over classes so that rare classes weigh as much as frequent ones."""
    if len(student.features) == 0:
        return student.features.sum() * 0.0
    dist = torch.linalg.vector_norm(teacher.features - student.features, dim=1)
    loss = dist.new_zeros(())
    for c in torch.unique(student.class_index):
        loss = loss + dist[student.class_index == c].mean()
    return loss


def context_similarity_loss(
    teacher_bev: torch.Tensor,
    student_bev: torch.Tensor,
    teacher: ObjectFeatures,
    student: ObjectFeatures,
    *,
    scaled: bool = True,
) -> torch.Tensor:
    """L_c (eqs. 3-5): MSE between the teacher's and student's class-attended BEV maps.

    Per frame and class, the query is the mean object feature (the mean of the dot products
    z_i . F equals the dot product with the mean z_i). The student attends its own grid,
    ``a_S = F_S * (mean z_S . F_S)``; the teacher's query attends the *student's* grid as in
    eq. 5, ``a_T = F_T * (mean z_T . F_S)``. ``scaled`` divides the similarity by sqrt(C), the
    scaled dot-product of the attention the paper builds on, which keeps the loss on the scale
    of L_det for wide feature maps. Summed over classes, averaged over frames with objects.
    """
    _, channels, height, width = student_bev.shape
    scale = channels**-0.5 if scaled else 1.0
    loss = student_bev.new_zeros((), dtype=torch.float64)
    frames = torch.unique(student.batch_index)
    for b in frames:
        in_frame = student.batch_index == b
        # mean_{c,p} (F_T s_T - F_S s_S)^2 = mean_p (s_T^2 |F_T|^2 - 2 s_T s_S F_T.F_S
        # + s_S^2 |F_S|^2) / C with the channel sums taken once per frame instead of full
        # (C, H*W) products per class. float64 keeps the expansion exact when F_T ~ F_S.
        f_s = student_bev[b].reshape(channels, -1).double()
        f_t = teacher_bev[b].reshape(channels, -1).double()
        tt, ts, ss = (f_t * f_t).sum(0), (f_t * f_s).sum(0), (f_s * f_s).sum(0)
        for c in torch.unique(student.class_index[in_frame]):
            rows = in_frame & (student.class_index == c)
            sim_s = scale * (student.features[rows].double().mean(0) @ f_s)
            sim_t = scale * (teacher.features[rows].double().mean(0) @ f_s)
            squared = sim_t * sim_t * tt - 2 * sim_t * sim_s * ts + sim_s * sim_s * ss
            loss = loss + squared.sum() / (channels * height * width)
    return (loss / max(len(frames), 1)).to(student_bev.dtype)
