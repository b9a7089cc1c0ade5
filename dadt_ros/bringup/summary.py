"""The bringup report, from what the graph published (``/diagnostics``, the adaptation status,
the model updates), the replay's own summary file and the held-out evaluation."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


def swap_lines(diagnostics: dict[str, str]) -> list[str]:
    """The model updates the detector applied, from its ``swaps_json`` diagnostic: the time to
    validate each and the gap between the last frame on the old model and the first on it."""
    try:
        swaps = json.loads(diagnostics.get("swaps_json") or "[]")
    except json.JSONDecodeError:
        return [f"swaps: unreadable swaps_json diagnostic {diagnostics['swaps_json']!r}"]
    lines = []
    for swap in swaps:
        if swap.get("kind") != "update":
            continue
        gap = swap.get("gap_ms")
        lines.append(
            f"swap {swap['from']} -> {swap['to']}: validated in {swap['validated_ms']} ms, "
            + (
                f"{gap} ms between the last frame on the old model and the first on it"
                if gap is not None
                else "no frame ran on it before the end"
            )
        )
    return lines


@dataclass
class BringupSummary:
    """What a ``dadt bringup`` run did: its bag and directory, the nodes' counts and
    model swaps, the adaptation runs, and the before/after scores."""

    bag: Path
    work_dir: Path
    interrupted: bool = False
    replayed: str = ""
    inference: dict[str, str] = field(default_factory=dict)
    adaptation: dict[str, Any] = field(default_factory=dict)
    updates_received: int = 0
    ap_lines: list[str] = field(default_factory=list)
    rendered: str = ""
    recorded: str = ""
    exits: dict[str, int] = field(default_factory=dict)

    @property
    def swaps(self) -> list[str]:
        """One line per model swap the inference node reported."""
        return swap_lines(self.inference)

    def format(self) -> str:
        """The summary as printed at the end of the run."""
        inf = self.inference
        lines = [
            f"bringup summary{' (interrupted)' if self.interrupted else ''}: {self.bag}",
            f"  replay: {self.replayed or 'did not run'}",
            f"  inference: {inf.get('processed', '?')} frames processed, "
            f"{inf.get('skipped', '?')} skipped, {inf.get('rejected', '?')} rejected, "
            f"latency p50 {inf.get('latency_p50_ms', '?')} ms, serving "
            f"{inf.get('model_version', '?')}",
            f"  model updates: {self.updates_received} published, "
            f"{inf.get('updates_accepted', '?')} applied, {inf.get('updates_refused', '?')} "
            f"refused by the detector",
        ]
        lines += [f"    {swap}" for swap in self.swaps]
        if self.adaptation:
            runs = self.adaptation.get("runs", {})
            lines.append(
                f"  adaptation: {self.adaptation.get('buffer_size', '?')} frames buffered; runs "
                + ", ".join(f"{n} {k}" for k, n in runs.items())
            )
        lines += [f"  {line}" for line in self.ap_lines]
        if self.recorded:
            lines.append(f"  recorded: {self.recorded}")
        if self.rendered:
            lines.append(f"  rendered: {self.rendered}")
        lines.append(f"  logs: {self.work_dir / 'logs'}")
        lines.append("  exits: " + ", ".join(f"{k} {v}" for k, v in self.exits.items()))
        return "\n".join(lines)
