"""Loading labelled frames for detection and scoring: a KITTI object-layout root (real or
simulated) or a Waymo v1 ``.tfrecord``, a range of frame positions in it, read lazily."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import overload

import numpy as np

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.kitti import KittiDataset, KittiFormatError


def parse_frame_range(text: str) -> slice:
    """``"A:B"`` (half-open, either end may be left out) or ``"A"`` (one frame) -> a slice of
    frame positions; :class:`ValueError` on anything else."""
    start_text, colon, stop_text = text.partition(":")
    try:
        start = int(start_text) if start_text.strip() else None
        stop = int(stop_text) if stop_text.strip() else None
    except ValueError:
        raise ValueError(f"frame range {text!r}: expected A:B with whole numbers") from None
    if not colon:
        if start is None:
            raise ValueError(f"frame range {text!r}: expected A:B with whole numbers")
        stop = start + 1
    if (start is not None and start < 0) or (stop is not None and stop < 0):
        raise ValueError(f"frame range {text!r}: positions must be >= 0")
    if start is not None and stop is not None and stop <= start:
        raise ValueError(f"frame range {text!r} selects no frames (B must be > A)")
    return slice(start, stop)


class KittiFrames(Sequence[LabelledFrame]):
    """Frames of a :class:`KittiDataset` at the given positions, read lazily."""

    def __init__(self, dataset: KittiDataset, positions: Sequence[int]) -> None:
        self.dataset = dataset
        self.positions = list(positions)

    def __len__(self) -> int:
        return len(self.positions)

    @overload
    def __getitem__(self, index: int) -> LabelledFrame: ...

    @overload
    def __getitem__(self, index: slice) -> KittiFrames: ...

    def __getitem__(self, index: int | slice) -> LabelledFrame | KittiFrames:
        if isinstance(index, slice):
            return KittiFrames(self.dataset, self.positions[index])
        return self.dataset[self.positions[index]]


def labels_only(frame: LabelledFrame) -> LabelledFrame:
    """The frame without its points, so a long evaluation does not hold every scan."""
    return dataclasses.replace(frame, points=np.zeros((0, 4), dtype=np.float32), ring=None)


def _waymo_frames(path: Path, frame_range: slice) -> Iterator[LabelledFrame]:
    from dadt_ros.data.waymo import read_waymo_frames

    for frame in itertools.islice(read_waymo_frames(path), frame_range.start, frame_range.stop):
        if frame.meta.get("has_points") is False:
            raise ValueError(
                f"{path}: frame {frame.frame_id} holds no LiDAR points ("
                f"{frame.meta.get('points_note', 'no TOP range image')}): nothing to detect on"
            )
        yield frame


def load_frames(
    data: str | Path,
    *,
    split: str | None = None,
    frame_range: slice | None = None,
    require_calib: bool = False,
) -> Iterable[LabelledFrame]:
    """Labelled frames of a KITTI object-layout root (real or simulated) or of a Waymo v1
    ``.tfrecord`` file, optionally one ``split`` (KITTI ``ImageSets/<split>.txt``) and a range of
    positions in it. ``require_calib`` refuses a KITTI frame without ``calib/<id>.txt`` up front
    and a Waymo file altogether (camera-frame output needs the KITTI camera)."""
    data = Path(data)
    frame_range = frame_range or slice(None)
    if data.is_file() and ".tfrecord" in data.name:
        if require_calib:
            raise ValueError(f"{data}: a Waymo record has no KITTI camera calibration")
        if split is not None:
            raise ValueError("--split names a KITTI ImageSets file; a Waymo record has none")
        return _waymo_frames(data, frame_range)
    dataset = KittiDataset(data, split=split)
    positions = range(len(dataset))[frame_range]
    if len(positions) == 0:
        raise ValueError(f"{data}: no frames selected ({len(dataset)} in the dataset)")
    calib_dir = dataset.training / "calib"
    missing = [
        dataset.frame_ids[i]
        for i in positions
        if not (calib_dir / f"{dataset.frame_ids[i]}.txt").is_file()
    ]
    if missing:
        raise KittiFormatError(
            f"{calib_dir}: {len(missing)} frame(s) have no calibration file, e.g. {missing[0]}.txt "
            "(a KITTI-layout root needs one per frame)"
        )
    return KittiFrames(dataset, positions)
