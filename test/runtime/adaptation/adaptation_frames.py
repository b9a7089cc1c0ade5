"""Frames and buffers for the adaptation tests: small labelled synthetic scans with rings."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.runtime.adaptation.held_out import AdaptationBuffer, with_ring_column
from dadt_ros.train.synthetic import synthetic_frames


def labelled(count: int, start: int = 0) -> list[LabelledFrame]:
    """``count`` labelled frames, stamped 0.1 s apart, each point on one of 32 rings."""
    frames = synthetic_frames(
        count, seed=start, ground_points=300, x_range=(3, 23), y_range=(-9, 9)
    )
    for index, frame in enumerate(frames):
        frame.stamp_ns = (start + index + 1) * 100_000_000
        frame.ring = np.arange(len(frame.points)) % 32
    return frames


def filled_buffer(directory: Path, count: int, capacity: int = 100) -> AdaptationBuffer:
    """A buffer in ``directory`` holding ``labelled(count)``."""
    buffer = AdaptationBuffer(directory, capacity)
    for frame in labelled(count):
        buffer.add(with_ring_column(frame))
    return buffer
