"""The detector, split as OpenPCDet splits it: ``backbone`` f (3D encoder + BEV encoder) produces
the BEV feature map ``F``; ``dense_head`` g turns ``F`` into maps, losses and boxes. DADT needs the
split explicitly: it reads ``F``, re-initialises g while keeping f, and runs a frozen copy of f.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from fractions import Fraction
from typing import Any

import numpy as np
import torch
from torch import nn

from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.compute.precision import PrecisionChoice, choose_precision, config_preference
from dadt_ros.compute.threads import tick_threads
from dadt_ros.data.frame import Detections

# Importing the component modules registers their names.
from dadt_ros.models import bev_encoder as _bev_encoder  # noqa: F401
from dadt_ros.models import center_head as _center_head  # noqa: F401
from dadt_ros.models import encoders_3d as _encoders_3d  # noqa: F401
from dadt_ros.models.grid import BevGrid, VoxelGrid
from dadt_ros.models.registry import BEV_ENCODERS, DENSE_HEADS, ENCODERS_3D, ModelConfigError
from dadt_ros.models.voxelize import points_to_batch

_REQUIRED = ("point_range", "voxel_size", "encoder_3d", "bev_encoder", "head")

#: Maps a dense engine returns: the head's outputs (see :class:`~dadt_ros.models.center_head`).
DenseEngine = Callable[[torch.Tensor], dict[str, torch.Tensor]]


def bf16_autocast(device: torch.device, bf16: bool) -> torch.autocast:
    """bf16 autocast on ``device`` when ``bf16``, else an explicit fp32 region."""
    if not bf16:
        # Also switches off an autocast the caller may have opened around us.
        return torch.autocast(device.type, enabled=False)
    return torch.autocast(device.type, dtype=torch.bfloat16)


class Backbone(nn.Module):
    """f: ``forward(batch) -> F`` (``B x C x H x W``). The sparse 3D part always runs in fp32
    (spconv has no bf16 CPU kernels); the dense BEV encoder runs in bf16 when ``bf16``."""

    def __init__(self, encoder_3d: nn.Module, bev_encoder: nn.Module, bf16: bool) -> None:
        super().__init__()
        self.encoder_3d = encoder_3d
        self.bev_encoder = bev_encoder
        self.bf16 = bf16

    def forward(self, batch: dict) -> torch.Tensor:
        device = batch["points"].device
        with torch.autocast(device.type, enabled=False):
            bev = self.encoder_3d(batch)
        with bf16_autocast(device, self.bf16):
            return self.bev_encoder(bev)


class Detector(nn.Module):
    """Build from the ``model`` section of a config (see ``config/models/*.yaml``).

    Training: ``out = detector(batch)`` (through DDP when distributed) gives ``{"bev": F,
    "head": maps}``; then ``detector.loss(out["head"], detector.build_targets(batch))``.

    The dense layers run in the precision :func:`~dadt_ros.compute.precision.choose_precision`
    picks for the device the detector sits on (re-chosen when it moves). For serving,
    :func:`~dadt_ros.models.serving.prepare_for_inference` may attach a faster dense engine to
    :meth:`predict`; it is dropped as soon as the weights can change (training mode, loading a
    state dict, a new head).
    """

    def __init__(self, config: dict[str, Any]) -> None:
        super().__init__()
        missing = [key for key in _REQUIRED if key not in config]
        if missing:
            raise ModelConfigError(f"model config lacks {', '.join(missing)}")
        self.config = copy.deepcopy(config)
        self.class_names: tuple[str, ...] = tuple(config.get("class_names", CLASS_NAMES))
        runtime = config.get("runtime", {})
        self.precision_preference = config_preference(runtime)
        self.precision: PrecisionChoice = choose_precision(self.precision_preference, "cpu")
        self.channels_last = bool(runtime.get("channels_last", False))
        self._dense_engine: DenseEngine | None = None
        #: Set by :func:`~dadt_ros.models.serving.prepare_for_inference` (what was chosen, why).
        self.serving_plan: Any = None
        self.voxel_grid = VoxelGrid.from_config(config["point_range"], config["voxel_size"])
        encoder_3d = ENCODERS_3D.build(config["encoder_3d"], grid=self.voxel_grid)
        bev_encoder = BEV_ENCODERS.build(config["bev_encoder"], in_channels=encoder_3d.out_channels)
        stride = encoder_3d.bev_stride * Fraction(bev_encoder.stride)
        if stride.denominator != 1:
            raise ModelConfigError(
                f"BEV cells must be whole voxels; the encoders give {stride} voxels"
            )
        self.bev_grid: BevGrid = self.voxel_grid.bev(int(stride))
        self.bev_channels: int = bev_encoder.out_channels
        self.backbone = Backbone(encoder_3d, bev_encoder, self.precision.bf16)
        self.dense_head = self._build_head()
        if self.channels_last:
            # Only the dense 2D parts: spconv weights are 5-D and have no channels-last form.
            bev_encoder.to(memory_format=torch.channels_last)
            self.dense_head.to(memory_format=torch.channels_last)

    def _build_head(self) -> nn.Module:
        return DENSE_HEADS.build(
            self.config["head"],
            in_channels=self.bev_channels,
            grid=self.bev_grid,
            class_names=self.class_names,
        )

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    @property
    def bf16(self) -> bool:
        """Whether the dense layers run under bf16 autocast."""
        return self.precision.bf16

    def _apply(self, fn: Any, recurse: bool = True) -> Detector:
        # .to()/.cuda()/.cpu() end here: the precision follows the device the weights are on.
        super()._apply(fn, recurse)
        self.precision = choose_precision(self.precision_preference, self.device)
        self.backbone.bf16 = self.precision.bf16
        self._dense_engine = None
        return self

    def set_precision(self, choice: PrecisionChoice) -> None:
        self.precision = choice
        self.backbone.bf16 = choice.bf16

    def set_channels_last(self, channels_last: bool) -> None:
        """Memory format of the dense 2D parts (spconv weights are 5-D: no channels-last form)."""
        fmt = torch.channels_last if channels_last else torch.contiguous_format
        self.backbone.bev_encoder.to(memory_format=fmt)
        self.dense_head.to(memory_format=fmt)
        self.channels_last = channels_last

    # ------------------------------------------------------------------------------ serving

    @property
    def dense_engine(self) -> DenseEngine | None:
        return self._dense_engine

    def set_dense_engine(self, engine: DenseEngine | None) -> None:
        """Serve :meth:`predict`'s dense layers (BEV canvas -> head maps) with ``engine``, which
        must compute what this detector's current weights do. Cleared when they can change."""
        self._dense_engine = engine

    def train(self, mode: bool = True) -> Detector:
        if mode:
            self._dense_engine = None  # weights are about to change
        return super().train(mode)

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        self._dense_engine = None
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def __getstate__(self) -> dict[str, Any]:
        # Copies (teacher, EMA, pickles) never share or carry an engine bound to these weights.
        state = super().__getstate__()
        state["_dense_engine"] = None
        return state

    def bev_canvas(self, batch: dict) -> torch.Tensor:
        """The 3D encoder's output, the dense layers' input: ``B x C x H x W``, fp32."""
        with torch.autocast(batch["points"].device.type, enabled=False):
            return self.backbone.encoder_3d(batch)

    def forward(self, batch: dict) -> dict[str, Any]:
        bev = self.extract_bev(batch)
        return {"bev": bev, "head": self.head(bev)}

    def extract_bev(self, batch: dict) -> torch.Tensor:
        """F = f(points): ``B x C x H x W`` on :attr:`bev_grid` (bf16 when the config says so)."""
        return self.backbone(batch)

    def head(self, bev: torch.Tensor) -> dict[str, torch.Tensor]:
        """g(F): dict of dense maps ``heatmap``, ``offset``, ``z``, ``dims``, ``rot``."""
        if self.channels_last:
            bev = bev.contiguous(memory_format=torch.channels_last)
        with bf16_autocast(bev.device, self.bf16):
            return self.dense_head(bev)

    def build_targets(self, batch: dict) -> dict[str, torch.Tensor]:
        return self.dense_head.targets(batch)

    def loss(
        self, head_out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Detection loss and its components (floats, for logging)."""
        return self.dense_head.loss(head_out, targets)

    def decode(
        self, head_out: dict[str, torch.Tensor], score_threshold: float | None = None
    ) -> list[Detections]:
        return self.dense_head.decode(head_out, score_threshold)

    @torch.no_grad()
    def predict(
        self, points_list: list[np.ndarray | torch.Tensor], score_threshold: float | None = None
    ) -> list[Detections]:
        """Boxes per frame from ``(N, >=4)`` points (x, y, z, intensity 0..1), LiDAR frame."""
        if len(points_list) == 0:
            return []
        if self.device.type == "cpu":
            tick_threads()  # follow the load between frames, in the thread that runs them
        was_training = self.training
        self.eval()
        try:
            batch = points_to_batch(points_list, self.device)
            engine = self._dense_engine
            if engine is not None:
                return self.decode(engine(self.bev_canvas(batch)), score_threshold)
            return self.decode(self.head(self.extract_bev(batch)), score_threshold)
        finally:
            self.train(was_training)

    def reset_head(self, seed: int) -> None:
        """Replace g by a freshly initialised one (same architecture), seeded, leaving the global
        RNG untouched. Optimisers holding the old head's parameters must be rebuilt."""
        device = self.device
        devices = [device] if device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed)
            head = self._build_head()
        head.to(device)
        if self.channels_last:
            head.to(memory_format=torch.channels_last)
        self.dense_head = head
        self._dense_engine = None

    def num_parameters(self) -> dict[str, int]:
        return {
            "backbone": sum(p.numel() for p in self.backbone.parameters()),
            "dense_head": sum(p.numel() for p in self.dense_head.parameters()),
        }


def build_detector(model_config: dict[str, Any]) -> Detector:
    return Detector(model_config)


def unwrap(model: nn.Module) -> Detector:
    """The :class:`Detector` inside a DDP (or similar ``.module``) wrapper."""
    while not isinstance(model, Detector) and hasattr(model, "module"):
        model = model.module
    if not isinstance(model, Detector):
        raise TypeError(f"expected a Detector, got {type(model).__name__}")
    return model
