"""The validation gate: whether a run's weights may replace the current model's."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class GateDecision:
    """Whether a run's weights are published, and why."""

    accepted: bool
    reason: str


def validation_gate(
    val_ap: float, base_ap: float, tolerance_ap: float, val_objects: int
) -> GateDecision:
    """Publish only weights that are not worse than the model they would replace, on the same
    held-out frames, by more than ``tolerance_ap`` points, and only if there was something to
    score them on."""
    if val_objects <= 0:
        return GateDecision(False, "the held-out frames have no labelled objects to validate on")
    if not math.isfinite(val_ap):
        return GateDecision(False, f"validation AP is {val_ap}")
    verdict = f"validation AP {val_ap:.2f} vs {base_ap:.2f} of the current model"
    if val_ap >= base_ap - tolerance_ap:
        return GateDecision(True, f"{verdict} (tolerance {tolerance_ap:g})")
    return GateDecision(False, f"{verdict}: worse by more than {tolerance_ap:g}")
