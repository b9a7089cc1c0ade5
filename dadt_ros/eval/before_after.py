"""The AP of models before and after an adaptation on named held-out frames: the score the
adaptation gate validates with (:func:`dadt_ros.eval.runner.mean_class_ap`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dadt_ros.data.frame import LabelledFrame


@dataclass(frozen=True)
class HeldOut:
    """Frames kept out of training, named: ``where`` says which split they are."""

    frames: list[LabelledFrame]
    where: str

    @property
    def names(self) -> list[str]:
        """The frame ids, in order."""
        return [frame.frame_id for frame in self.frames]

    def labelled(self) -> HeldOut:
        """The frames that have at least one labelled box."""
        return HeldOut([f for f in self.frames if len(f.boxes)], self.where)


@dataclass(frozen=True)
class ModelScore:
    """One model's score on the held-out frames."""

    label: str  # "before" / "after"
    version: str
    checkpoint: Path
    score: float


def held_out_scores(
    models: Sequence[tuple[str, str, Path]], held_out: HeldOut, metric: str
) -> list[ModelScore]:
    """``(label, version, checkpoint)`` each scored on the labelled frames of ``held_out``
    (mean over classes: KITTI moderate 3D AP R40, or Waymo LEVEL_1 AP)."""
    from dadt_ros.eval.runner import mean_class_ap
    from dadt_ros.models.checkpoint import load_checkpoint

    frames = held_out.labelled().frames
    if not frames:
        raise ValueError(f"no labelled {held_out.where} to evaluate on")
    scores = []
    for label, version, path in models:
        model, _ = load_checkpoint(path)
        scores.append(ModelScore(label, version, path, mean_class_ap(model, frames, metric)))
    return scores
