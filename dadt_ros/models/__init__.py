"""LiDAR 3D detector (PyTorch): backbone f (3D encoder + BEV encoder) -> BEV map F -> head g."""

import logging

from dadt_ros.models.checkpoint import (
    CheckpointError,
    CheckpointMeta,
    load_checkpoint,
    save_checkpoint,
)
from dadt_ros.models.config import load_config
from dadt_ros.models.detector import Backbone, Detector, build_detector, unwrap
from dadt_ros.models.grid import BevGrid, VoxelGrid
from dadt_ros.models.registry import ModelConfigError
from dadt_ros.models.voxelize import points_to_batch

# torch 2.13 warns once per process that is_fx_tracing also covers torch.export whenever a
# module asks it (spconv does, on every run): a notice for library authors, noise in our logs.
logging.getLogger("torch.fx._symbolic_trace").setLevel(logging.ERROR)

__all__ = [
    "Backbone",
    "BevGrid",
    "CheckpointError",
    "CheckpointMeta",
    "Detector",
    "ModelConfigError",
    "VoxelGrid",
    "build_detector",
    "load_checkpoint",
    "load_config",
    "points_to_batch",
    "save_checkpoint",
    "unwrap",
]
