"""Synthetic labelled frames for tests and benchmarks: a ground plane of points plus box-shaped
point clusters for Car, Pedestrian and Cyclist (each class with its own size and intensity)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from dadt_ros.data.frame import LabelledFrame

# Typical (length, width, height) in metres, and a mean intensity that sets the class apart.
CLASS_SHAPES: dict[str, tuple[tuple[float, float, float], float]] = {
    "Car": ((4.0, 1.7, 1.5), 0.5),
    "Pedestrian": ((0.7, 0.6, 1.75), 0.2),
    "Cyclist": ((1.8, 0.6, 1.7), 0.8),
    "Van": ((5.0, 2.0, 2.2), 0.4),
}
GROUND_Z = -1.7


def _surface_points(box: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Points on the four sides and the top of a box (a LiDAR sees no bottom)."""
    length, width, height = box[3:6]
    face = rng.integers(0, 5, size=count)
    u, v = rng.uniform(-0.5, 0.5, size=(2, count))
    local = np.zeros((count, 3))
    sides = {0: (0.5, None), 1: (-0.5, None), 2: (None, 0.5), 3: (None, -0.5)}
    for f, (fx, fy) in sides.items():
        m = face == f
        local[m, 0] = fx if fx is not None else u[m]
        local[m, 1] = fy if fy is not None else u[m]
        local[m, 2] = v[m]
    top = face == 4
    local[top] = np.stack([u[top], v[top], np.full(top.sum(), 0.5)], axis=1)
    local *= [length, width, height]
    cos, sin = np.cos(box[6]), np.sin(box[6])
    xy = local[:, :2] @ np.array([[cos, sin], [-sin, cos]])
    return np.column_stack([xy + box[:2], local[:, 2] + box[2]])


def synthetic_frame(
    rng: np.random.Generator,
    frame_id: str = "synthetic",
    *,
    counts: dict[str, int] | None = None,
    x_range: tuple[float, float] = (4.0, 45.0),
    y_range: tuple[float, float] = (-20.0, 20.0),
    ground_points: int = 6000,
    points_per_m2: float = 40.0,
) -> LabelledFrame:
    """One frame with ``counts`` objects per class (default 2 Car, 1 Pedestrian, 1 Cyclist),
    non-overlapping, standing on a flat ground at z = -1.7 m."""
    counts = counts if counts is not None else {"Car": 2, "Pedestrian": 1, "Cyclist": 1}
    boxes, names, clouds = [], [], []
    for name, count in counts.items():
        (length, width, height), intensity = CLASS_SHAPES[name]
        for _ in range(count):
            for _attempt in range(50):
                dims = np.array([length, width, height]) * rng.uniform(0.9, 1.1, size=3)
                centre = [rng.uniform(*x_range), rng.uniform(*y_range), GROUND_Z + dims[2] / 2]
                box = np.array([*centre, *dims, rng.uniform(-np.pi, np.pi)])
                reach = np.hypot(*dims[:2]) / 2
                if all(
                    np.hypot(*(box[:2] - b[:2])) > reach + np.hypot(*b[3:5]) / 2 + 0.3
                    for b in boxes
                ):
                    break
            area = 2 * (dims[0] + dims[1]) * dims[2] + dims[0] * dims[1]
            xyz = _surface_points(box, max(30, int(area * points_per_m2)), rng)
            value = np.clip(rng.normal(intensity, 0.05, size=(len(xyz), 1)), 0, 1)
            clouds.append(np.hstack([xyz, value]))
            boxes.append(box)
            names.append(name)
    ground = np.column_stack(
        [
            rng.uniform(x_range[0] - 4.0, x_range[1] + 6.0, ground_points),
            rng.uniform(y_range[0] - 5.0, y_range[1] + 5.0, ground_points),
            rng.normal(GROUND_Z, 0.02, ground_points),
            rng.uniform(0.0, 0.1, ground_points),
        ]
    )
    points = np.concatenate([ground, *clouds]).astype(np.float32)
    return LabelledFrame(
        frame_id=frame_id,
        points=points,
        boxes=np.asarray(boxes).reshape(-1, 7),
        names=np.asarray(names, dtype=object),
        meta={"sensor": "synthetic"},
    )


def synthetic_frames(count: int, seed: int = 0, **options) -> list[LabelledFrame]:
    """``count`` random labelled frames (seeded), for tests and quick runs."""
    rng = np.random.default_rng(seed)
    return [synthetic_frame(rng, f"{index:06d}", **options) for index in range(count)]


#: Range of :func:`tiny_model_config`; pass ``x_range=(3, 23), y_range=(-10, 10)`` to
#: :func:`synthetic_frames` to keep objects inside it.
TINY_POINT_RANGE = [0.0, -12.8, -3.0, 25.6, 12.8, 1.0]


def tiny_model_config(encoder: str = "pillars") -> dict:
    """A small, fast ``model`` config (80 x 80 BEV at 0.32 m) for tests and quick experiments."""
    bev = {
        "name": "multiscale",
        "layer_nums": [1, 1],
        "layer_strides": [1, 2],
        "num_filters": [32, 64],
        "upsample_strides": [1, 2],
        "upsample_filters": [32, 32],
    }
    if encoder == "pillars":
        voxel_size = [0.32, 0.32, 4.0]
        encoder_3d = {"name": "pillars", "channels": 32}
    elif encoder == "second":
        voxel_size = [0.16, 0.16, 0.4]
        encoder_3d = {
            "name": "second",
            "channels": [16, 32],
            "strides": [1, 2],
            "blocks": [1, 1],
            "out_channels": 32,
        }
    else:
        raise ValueError(
            f"tiny_model_config: encoder must be 'pillars' or 'second', got {encoder!r}"
        )
    return {
        "class_names": ["Car", "Pedestrian", "Cyclist"],
        "point_range": list(TINY_POINT_RANGE),
        "voxel_size": voxel_size,
        "encoder_3d": encoder_3d,
        "bev_encoder": bev,
        "head": {"name": "center", "shared_channels": 32, "head_channels": 32},
        "runtime": {"precision": "auto", "channels_last": True},
    }


def save_tiny_checkpoint(
    path: str | Path,
    seed: int = 0,
    *,
    version: str | None = None,
    config: dict | None = None,
    edit: Callable | None = None,
) -> Path:
    """A randomly initialised :func:`tiny_model_config` detector (seeded) saved at ``path``;
    ``edit(model)`` may change its weights first (under no_grad). For tests and smoke runs."""
    import torch

    from dadt_ros.models.checkpoint import save_checkpoint
    from dadt_ros.models.detector import build_detector

    config = config or tiny_model_config()
    torch.manual_seed(seed)
    model = build_detector(config)
    if edit is not None:
        with torch.no_grad():
            edit(model)
    extra = {"version": version} if version else {}
    save_checkpoint(
        path, model, config={"model": config}, sensor="synthetic", data_summary={}, extra=extra
    )
    return Path(path)
