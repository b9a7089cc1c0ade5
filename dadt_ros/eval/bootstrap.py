"""Bootstrap confidence intervals over evaluation frames, for a paired comparison of models.

A test split of a few dozen frames scores each model once; how much of a gap between two models
is the luck of which frames were labelled? Resampling the frames with replacement and scoring
*both* models on the same resample (a paired bootstrap, Efron and Tibshirani, *An Introduction
to the Bootstrap*, 1993, ch. 13) gives the spread of the gap that frame sampling alone causes;
the percentile interval of those gaps is reported. An AP is not a mean over frames, so the
statistic is recomputed on every resample rather than averaged from per-frame values.

:func:`paired_bootstrap` is generic (any statistic of a set of item indices);
:func:`kitti_gap_intervals` applies it to KITTI AP R40 of two groups of runs (e.g. seeds of two
methods) on the same frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dadt_ros.data.frame import Detections, LabelledFrame


@dataclass(frozen=True)
class Interval:
    """A statistic on the original items (``estimate``) and its bootstrap percentile interval
    at ``level``; ``resamples`` counts the resamples the statistic was defined on (a resample
    without the ground truth a metric needs gives None and is left out)."""

    estimate: float | None
    low: float | None
    high: float | None
    level: float
    resamples: int

    @property
    def above_zero(self) -> bool:
        """The whole interval lies above 0: the gain is established at this level."""
        return self.low is not None and self.low > 0

    @property
    def below_zero(self) -> bool:
        return self.high is not None and self.high < 0

    def text(self, digits: int = 1) -> str:
        if self.estimate is None or self.low is None or self.high is None:
            return "n/a"
        return f"{self.estimate:+.{digits}f} [{self.low:+.{digits}f}, {self.high:+.{digits}f}]"

    def to_json(self) -> dict[str, float | int | None]:
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "level": self.level,
            "resamples": self.resamples,
        }


def resample_indices(items: int, resamples: int, seed: int) -> np.ndarray:
    """``resamples`` rows of ``items`` indices drawn with replacement (seeded)."""
    if items < 1 or resamples < 1:
        raise ValueError(f"need >= 1 item and >= 1 resample, got {items} and {resamples}")
    return np.random.default_rng(seed).integers(0, items, size=(resamples, items))


def paired_bootstrap(
    items: int,
    statistic: Callable[[np.ndarray], Mapping[str, float | None]],
    *,
    resamples: int = 1000,
    level: float = 0.95,
    seed: int = 0,
) -> dict[str, Interval]:
    """Percentile intervals of every value ``statistic(indices)`` returns, over ``resamples``
    resamples of ``range(items)`` with replacement. The caller computes both models' scores
    from the same ``indices`` inside ``statistic`` (that is what makes it paired)."""
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    original = statistic(np.arange(items))
    samples: dict[str, list[float]] = {name: [] for name in original}
    for indices in resample_indices(items, resamples, seed):
        for name, value in statistic(indices).items():
            if value is not None and math.isfinite(value) and name in samples:
                samples[name].append(float(value))
    tail = (1 - level) / 2 * 100
    out = {}
    for name, estimate in original.items():
        values = np.asarray(samples[name])
        low, high = (
            (float(np.percentile(values, tail)), float(np.percentile(values, 100 - tail)))
            if len(values)
            else (None, None)
        )
        out[name] = Interval(
            None if estimate is None else float(estimate), low, high, level, len(values)
        )
    return out


def kitti_gap_intervals(
    frames: Sequence[LabelledFrame],
    baseline: Sequence[Sequence[Detections]],
    candidate: Sequence[Sequence[Detections]],
    classes: Sequence[str],
    *,
    fov_only: bool = True,
    resamples: int = 1000,
    level: float = 0.95,
    seed: int = 0,
) -> dict[str, Interval]:
    """The gap ``mean AP(candidate runs) - mean AP(baseline runs)`` of KITTI AP R40 moderate,
    keys ``3d/<class>`` and ``bev/<class>``, with its interval over resamples of ``frames``.
    Each run is one model's detections on every frame (e.g. one seed); on each resample every
    run is scored on the same frames, so seeds and methods stay paired. With ``fov_only`` only
    ground truth in camera 2's view is scored, and the detections are expected to be restricted
    to it already (as :func:`dadt_ros.eval.predictions.evaluate_predictions` expects)."""
    from dadt_ros.eval.predictions import evaluate_predictions

    runs = [*baseline, *candidate]
    if not baseline or not candidate or any(len(r) != len(frames) for r in runs):
        raise ValueError("each run needs one detection set per frame, and both sides a run")
    if fov_only:  # restrict once: every resample would restrict the same frames again
        from dadt_ros.eval.camera_view import restrict_to_camera_view

        frames = [restrict_to_camera_view(f) for f in frames]

    def mean_ap(
        chosen: Sequence[Sequence[Detections]], indices: np.ndarray
    ) -> dict[str, list[float | None]]:
        picked = [frames[i] for i in indices]
        values: dict[str, list[float | None]] = {}
        for run in chosen:
            scored = evaluate_predictions(picked, [run[i] for i in indices], "kitti", classes)
            for cls in classes:
                for box in ("3d", "bev"):
                    ap = scored["classes"].get(cls, {}).get(f"{box}_r40", {}).get("moderate")
                    values.setdefault(f"{box}/{cls}", []).append(ap)
        return values

    def gap(indices: np.ndarray) -> dict[str, float | None]:
        low, high = mean_ap(runs[: len(baseline)], indices), mean_ap(runs[len(baseline) :], indices)
        out: dict[str, float | None] = {}
        for key, base in low.items():
            b = [v for v in base if v is not None]
            c = [v for v in high[key] if v is not None]
            defined = len(b) == len(base) and len(c) == len(high[key])
            out[key] = float(np.mean(c) - np.mean(b)) if defined else None
        return out

    return paired_bootstrap(len(frames), gap, resamples=resamples, level=level, seed=seed)
