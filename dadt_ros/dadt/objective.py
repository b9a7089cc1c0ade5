"""The DADT training objective: L = L_det + lambda_c * L_c + lambda_o * L_o (paper eq. 6).

A :class:`dadt_ros.train.trainer.LossStrategy`: the student is the model being trained; the
teacher is a frozen copy of the pre-trained backbone fed ``batch["teacher_points"]`` (the target
cloud resampled to the source sensor's beams, or the original cloud for the no-PLBG ablation).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dadt_ros.dadt.losses import (
    BevGeometry,
    context_similarity_loss,
    frame_cell_weights,
    object_similarity_loss,
    pool_object_features,
)
from dadt_ros.models.detector import Detector, unwrap


@dataclass(frozen=True)
class DadtWeights:
    """The weights of the DADT loss terms, and which of them are on."""

    lambda_c: float = 1.0
    lambda_o: float = 1.0
    use_lc: bool = True
    use_lo: bool = True
    scaled_similarity: bool = True


def bev_geometry(model: Detector) -> BevGeometry:
    """Where the model's BEV map ``F`` lies in the LiDAR frame."""
    grid = model.bev_grid
    return BevGeometry(
        x_min=float(grid.point_range[0]),
        y_min=float(grid.point_range[1]),
        cell_x=float(grid.cell_size[0]),
        cell_y=float(grid.cell_size[1]),
    )


def _gt_lists(batch: dict) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    boxes, classes = [], []
    for frame_boxes, frame_labels in zip(batch["gt_boxes"], batch["gt_labels"], strict=True):
        valid = frame_labels >= 0
        boxes.append(frame_boxes[valid])
        classes.append(frame_labels[valid])
    return boxes, classes


class DadtLoss:
    """Detection loss of the student plus the two BEV similarity regularisers to the teacher."""

    def __init__(self, teacher: nn.Module, geometry: BevGeometry, weights: DadtWeights) -> None:
        self.teacher = teacher
        self.geometry = geometry
        self.weights = weights

    def __call__(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        """The DADT loss of ``model`` on ``batch`` (detection plus the weighted teacher
        terms) and its float logs."""
        out = model(batch)
        detector = unwrap(model)
        l_det, logs = detector.loss(out["head"], detector.build_targets(batch))
        w = self.weights
        if not (w.use_lc or w.use_lo):
            return l_det, {"loss": float(l_det.detach()), **logs}
        self.teacher.eval()  # the Trainer's .train() on the student must not reach the teacher
        with torch.no_grad():
            teacher_batch = {"points": batch["teacher_points"], "batch_size": batch["batch_size"]}
            f_t = self.teacher(teacher_batch).float()
        f_s = out["bev"].float()
        boxes, classes = _gt_lists(batch)
        cells = frame_cell_weights(boxes, f_s.shape[2], f_s.shape[3], self.geometry)
        z_s = pool_object_features(f_s, boxes, classes, self.geometry, cells)
        z_t = pool_object_features(f_t, boxes, classes, self.geometry, cells)
        l_o = object_similarity_loss(z_t, z_s) if w.use_lo else f_s.new_zeros(())
        l_c = (
            context_similarity_loss(f_t, f_s, z_t, z_s, scaled=w.scaled_similarity)
            if w.use_lc
            else f_s.new_zeros(())
        )
        loss = l_det + w.lambda_c * l_c + w.lambda_o * l_o
        return loss, {
            "loss": float(loss.detach()),
            "loss_det": float(l_det.detach()),
            "loss_c": float(l_c.detach()),
            "loss_o": float(l_o.detach()),
            **logs,
        }
