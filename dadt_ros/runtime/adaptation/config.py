"""The adaptation node's settings for its runs: how they train and how they are judged and run."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dadt_ros.compute.threads import WORKER_NICE
from dadt_ros.dadt.options import BY_NAME, FinetuneOptions, from_node_values


class AdaptationError(ValueError):
    """Settings a run cannot use, or a run that cannot start (busy, too few frames)."""


@dataclass
class AdaptationConfig(FinetuneOptions):
    """How runs train (the finetuning options of :mod:`dadt_ros.dadt.options`, with the node's
    defaults) and how they are judged and run. AP values are in the evaluator's 0..100 points."""

    steps: int = BY_NAME["steps"].default_on_node
    validations: int = BY_NAME["validations"].default_on_node
    tolerance_ap: float = 1.0
    max_grad_norm: float = 1e6  # a logged (pre-clipping) norm above this stops the run; 0: off
    worker_threads: int = 0  # 0: the cores inference leaves (compute.threads.worker_threads)
    worker_nice: int = WORKER_NICE
    min_frames: int = 5

    def __post_init__(self) -> None:
        problems = self.problems()
        if not self.val_fraction > 0.0:  # the gate compares models on the held-out frames
            problems.append(f"val_fraction must be > 0, got {self.val_fraction}")
        if self.worker_threads < 0:
            problems.append(f"worker_threads must be >= 0 (0: auto), got {self.worker_threads}")
        if self.min_frames < 2:
            problems.append(
                f"min_frames must be >= 2 (one to train, one to validate), got {self.min_frames}"
            )
        if not self.tolerance_ap >= 0 or not self.max_grad_norm >= 0:
            problems.append("tolerance_ap and max_grad_norm must be >= 0")
        if not 0 <= self.worker_nice <= 19:
            problems.append(f"worker_nice must be 0..19, got {self.worker_nice}")
        if problems:
            raise AdaptationError("; ".join(problems))

    @classmethod
    def from_parameters(cls, values: dict[str, Any]) -> AdaptationConfig:
        """From the node's parameter values (other keys ignored; ``ros_unset`` means None)."""
        own = {name: values[name] for name in cls.__dataclass_fields__ if name in values}
        return cls(**{**own, **from_node_values(values)})

    def finetune_options(self) -> dict[str, Any]:
        """Keyword arguments of :class:`dadt_ros.dadt.tuner.FinetuneConfig`: the options, with
        the worker's threads (0: decided at run time, as the worker does)."""
        return {**self.options(), "threads": self.worker_threads}
