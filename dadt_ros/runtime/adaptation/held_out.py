"""Held-out frames and the buffer runs train from: which buffered frames validate (chosen by
sequence number, so a frame that validated one run is never trained on by a later one), the ring
column the buffer stores with the points, and the snapshot a run trains on."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.runtime.adaptation.files import link_or_copy
from dadt_ros.runtime.frame_buffer import Entry, FrameBuffer

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def is_held_out(seq: int, val_fraction: float) -> bool:
    """Whether buffer frame ``seq`` is a validation frame. The golden-ratio sequence spreads the
    held-out frames evenly (any window of n frames holds about ``val_fraction * n``) and a
    frame's part never changes as the buffer grows."""
    return ((seq + 1) * GOLDEN) % 1.0 < val_fraction


def with_ring_column(frame: LabelledFrame) -> LabelledFrame:
    """The frame with its ring as a 5th point column (the buffer stores points, not rings)."""
    if frame.ring is None:
        return frame
    points = np.hstack([frame.points[:, :4], frame.ring.astype(np.float32)[:, None]])
    return LabelledFrame(
        frame_id=frame.frame_id,
        points=points,
        boxes=frame.boxes,
        names=frame.names,
        difficulty=frame.difficulty,
        stamp_ns=frame.stamp_ns,
        meta=dict(frame.meta),
    )


def split_ring_column(frame: LabelledFrame) -> LabelledFrame:
    """Undo :func:`with_ring_column` (float32 holds beam indices exactly)."""
    if frame.points.shape[1] < 5:
        return frame
    frame.ring = frame.points[:, 4].astype(np.int64)
    frame.points = np.ascontiguousarray(frame.points[:, :4])
    return frame


def read_frames(directory: str | Path) -> list[LabelledFrame]:
    """The frames of a buffer directory, rings restored."""
    buffer = FrameBuffer(directory, capacity=10**9)
    return [split_ring_column(f) for f in buffer.frames()]


class AdaptationBuffer(FrameBuffer):
    """A :class:`FrameBuffer` that can hand a training run a consistent snapshot of itself."""

    def snapshot(self, dest: str | Path, val_fraction: float) -> tuple[int, int]:
        """Hard-link the buffered frames into ``dest/train`` and ``dest/val`` (held-out by
        :func:`is_held_out`), each a buffer directory of its own. Returns both counts."""
        dest = Path(dest)
        parts = {"train": dest / "train", "val": dest / "val"}
        with self._lock:  # add() holds it too, so no frame is evicted mid-snapshot
            entries = list(self._entries)
            chosen: dict[str, list[Entry]] = {"train": [], "val": []}
            for entry in entries:
                chosen["val" if is_held_out(entry["seq"], val_fraction) else "train"].append(entry)
            for name, folder in parts.items():
                folder.mkdir(parents=True, exist_ok=True)
                for entry in chosen[name]:
                    link_or_copy(self.directory / entry["file"], folder / entry["file"])
                lines = "".join(json.dumps(entry) + "\n" for entry in chosen[name])
                (folder / self.INDEX).write_text(lines, encoding="utf-8")
        return len(chosen["train"]), len(chosen["val"])

    def held_out_frames(self, val_fraction: float) -> list[LabelledFrame]:
        """The buffered validation frames (rings restored), oldest first."""
        with self._lock:
            entries = [e for e in self._entries if is_held_out(e["seq"], val_fraction)]
        return [split_ring_column(self._read(e)) for e in entries]
