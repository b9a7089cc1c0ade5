"""Checks on the labels that arrive for buffered frames."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def label_problem(
    boxes: np.ndarray, names: Sequence[str] | np.ndarray, frame_id: str
) -> str | None:
    """Why a label array cannot train a detector (a short key), or None when it can."""
    if not frame_id:
        return "unknown_frame"
    if len(boxes) and not np.isfinite(boxes).all():
        return "non_finite_box"
    # KITTI's DontCare regions are 2D only: they arrive with a zero-size 3D box, and are fine.
    sized = np.array([str(name) != "DontCare" for name in names], dtype=bool)
    if len(boxes) and (boxes[sized, 3:6] <= 0).any():
        return "non_positive_size"
    if any(not str(name).strip() for name in names):
        return "empty_class"
    return None
