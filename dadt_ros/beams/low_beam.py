"""Labelled frames seen through PLBG (:func:`dadt_ros.beams.pseudo_low_beam`): what DADT's
teacher sees, for scoring a model on it."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator, Sequence

from dadt_ros.beams.plbg import pseudo_low_beam
from dadt_ros.data.frame import LabelledFrame


def low_beam_frames(
    frames: Iterable[LabelledFrame],
    target_beams: int | None = None,
    source_elevations_deg: Sequence[float] | None = None,
) -> Iterator[LabelledFrame]:
    """``frames`` with their clouds PLBG-resampled (what DADT's teacher sees); the labels stay
    those of the full cloud, so a score measures the model on the sparser view of the scene."""
    for frame in frames:
        result = pseudo_low_beam(
            frame.points,
            target_beams,
            source_elevations_deg=source_elevations_deg,
            ring=frame.ring,
        )
        mask = result.mask
        ring = None if frame.ring is None else frame.ring[mask]
        yield dataclasses.replace(frame, points=frame.points[mask], ring=ring)
