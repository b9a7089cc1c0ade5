"""What a run's trainer has written so far: steps, loss, gradient norms and validations."""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

VALIDATIONS_FILE = "validations.jsonl"  # dadt.tuner's, named here too: that module needs torch


@dataclass
class TrainingLog:
    """What a run's trainer log says so far."""

    steps: int = 0
    max_grad_norm: float = 0.0
    exploded: tuple[int, float] | None = None  # (step, grad_norm) of the first bad step
    loss: float | None = None  # at the last logged step
    val_ap: float | None = None  # of the last validation during the run


def read_training_log(run_dir: Path, limit: float) -> TrainingLog:
    """Steps done and the first step whose grad_norm is non-finite or above ``limit`` (0: no
    limit) in the newest ``log.csv`` under ``run_dir`` (an incomplete last row is skipped)."""
    logs = sorted(run_dir.rglob("log.csv"), key=lambda p: p.stat().st_mtime)
    out = TrainingLog()
    out.val_ap = _last_validation(run_dir)
    if not logs:
        return out
    text = logs[-1].read_text(encoding="utf-8", errors="replace")
    complete = text[: text.rfind("\n") + 1]  # the trainer may be writing the last row
    for row in csv.DictReader(io.StringIO(complete)):
        if row.get("kind") != "step":
            continue
        try:
            step = int(row["step"])
            cell = row.get("grad_norm")
            norm = float(cell) if cell else None
        except (TypeError, ValueError, KeyError):
            continue
        out.steps = max(out.steps, step)
        loss = _float_or_none(row.get("loss"))
        out.loss = loss if loss is not None else out.loss
        if norm is None:
            continue
        if math.isfinite(norm):
            out.max_grad_norm = max(out.max_grad_norm, norm)
        bad = not math.isfinite(norm) or (limit > 0 and norm > limit)
        if bad and out.exploded is None:
            out.exploded = (step, norm)
    return out


def _float_or_none(cell: str | None) -> float | None:
    try:
        return float(cell) if cell else None
    except ValueError:
        return None


def _last_validation(run_dir: Path) -> float | None:
    """The score of the newest complete line of the tuner's ``validations.jsonl``."""
    for path in run_dir.rglob(VALIDATIONS_FILE):
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
        for line in reversed(lines):
            try:
                return float(json.loads(line)["val_score"])
            except (ValueError, KeyError, TypeError):
                continue
    return None
