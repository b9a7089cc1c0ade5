"""DADT's teacher: a frozen copy of the pre-trained backbone. Frozen weights let its dense BEV
encoder run in ONNX Runtime for the whole run (2-3x faster than PyTorch's fp32 on an AVX2 CPU,
docs/performance.md); the sparse 3D encoder stays in PyTorch (spconv)."""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn

from dadt_ros.compute.onnx_dense import OnnxDense, onnxruntime_available
from dadt_ros.compute.options import current_options
from dadt_ros.models.detector import Backbone, Detector, bf16_autocast
from dadt_ros.models.serving import example_canvas


class _Features(nn.Module):
    """A BEV encoder whose one output is named, as :class:`OnnxDense` expects."""

    def __init__(self, bev_encoder: nn.Module) -> None:
        super().__init__()
        self.bev_encoder = bev_encoder

    def forward(self, canvas: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"features": self.bev_encoder(canvas)}


class FrozenTeacher(nn.Module):
    """``teacher(batch) -> F_t``, like the backbone it copies, always in eval mode."""

    def __init__(self, backbone: Backbone, engine: OnnxDense | None) -> None:
        super().__init__()
        self.backbone = backbone
        self.engine = engine

    @property
    def bf16(self) -> bool:
        return bool(self.backbone.bf16)

    def train(self, mode: bool = True) -> FrozenTeacher:
        return super().train(False)  # batch norm keeps the source statistics

    def forward(self, batch: dict) -> torch.Tensor:
        if self.engine is None:
            return self.backbone(batch)
        device = batch["points"].device
        with torch.autocast(device.type, enabled=False):
            canvas = self.backbone.encoder_3d(batch)
        return self.engine(canvas)["features"].to(device)

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["engine"] = None  # a copy runs in PyTorch; the session is not copyable
        return state


def teacher_engine_wanted(model: Detector, backend: str) -> bool:
    """ONNX Runtime for the teacher's BEV encoder: when asked, or by default (``auto``) where the
    dense layers run in fp32 on a CPU (on native-bf16 CPUs PyTorch's bf16 is the fast path).
    Never for a model on a GPU: the ONNX Runtime installed is its CPU build."""
    if model.device.type != "cpu":
        return False
    if backend == "torch" or not onnxruntime_available():
        return False
    if backend == "onnxruntime":
        return True
    return model.device.type == "cpu" and not model.bf16


def frozen_teacher(model: Detector, backend: str | None = None) -> FrozenTeacher:
    """A frozen copy of ``model``'s backbone in eval mode (batch norm uses its source
    statistics); ``backend`` defaults to the process's compute options."""
    backbone = copy.deepcopy(model.backbone)
    backbone.eval()
    for p in backbone.parameters():
        p.requires_grad_(False)
    engine = None
    if teacher_engine_wanted(model, backend or current_options().backend):
        with bf16_autocast(torch.device("cpu"), False):
            engine = OnnxDense(
                _Features(backbone.bev_encoder), example_canvas(model), torch.get_num_threads()
            )
    return FrozenTeacher(backbone, engine)
