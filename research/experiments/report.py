"""Aggregation over seeds and the markdown report.

Numbers: a cell group's mean and sample std over seeds (:func:`aggregate`); a method's gap to
the baseline is the difference of the means, and it *exceeds the seeds' std* when it is larger
than the larger of the two groups' stds (:func:`compare`). Seeds pair the frame samples (both
methods finetune on the same frames for one seed), so the paired wins are counted too.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Stat:
    mean: float | None
    std: float | None
    n: int
    values: list[float] = field(default_factory=list)

    def text(self, digits: int = 2) -> str:
        if self.mean is None:
            return "n/a"
        if self.n == 1:
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}"


def aggregate(values: Iterable[float | None]) -> Stat:
    """Mean and sample std (ddof 1; 0 for one value) of the values that are not None/NaN."""
    kept = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not kept:
        return Stat(None, None, 0, [])
    arr = np.asarray(kept)
    std = float(arr.std(ddof=1)) if len(arr) > 1 else 0.0
    return Stat(float(arr.mean()), std, len(arr), kept)


@dataclass
class Gap:
    """``other`` minus ``base``: the difference of means, the larger std, and paired wins."""

    value: float | None
    threshold: float | None
    exceeds: bool | None  # None: fewer than two seeds on a side, no spread to compare with
    wins: int = 0
    pairs: int = 0

    def text(self, digits: int = 2) -> str:
        return "n/a" if self.value is None else f"{self.value:+.{digits}f}"

    def verdict(self) -> str:
        if self.value is None:
            return "n/a"
        if self.exceeds is None:
            return "1 seed: no std"
        if not self.exceeds:
            return f"no (std {self.threshold:.2f})"
        return f"yes (std {self.threshold:.2f})"

    def wins_text(self) -> str:
        return f"{self.wins}/{self.pairs}" if self.pairs else "n/a"


def compare(base: Mapping[Any, float | None], other: Mapping[Any, float | None]) -> Gap:
    """Gap of ``other`` over ``base``, both ``seed -> value`` (or any pairing key, e.g. fold and
    seed)."""
    a, b = aggregate(base.values()), aggregate(other.values())
    if a.mean is None or b.mean is None:
        return Gap(None, None, None)
    value = b.mean - a.mean
    paired = [
        (base[s], other[s])
        for s in base
        if s in other and base[s] is not None and other[s] is not None
    ]
    wins = sum(o > v for v, o in paired)
    if a.n < 2 or b.n < 2:
        return Gap(value, None, None, wins, len(paired))
    threshold = max(a.std, b.std)
    return Gap(value, threshold, abs(value) > threshold, wins, len(paired))


def gap_stats(base: Mapping[int, float | None], other: Mapping[int, float | None]) -> dict:
    """:func:`compare` as plain JSON."""
    gap = compare(base, other)
    return {
        "gap": gap.value,
        "std_threshold": gap.threshold,
        "exceeds_std": gap.exceeds,
        "paired_wins": gap.wins,
        "pairs": gap.pairs,
    }


def stat_json(stat: Stat) -> dict[str, Any]:
    return {"mean": stat.mean, "std": stat.std, "n": stat.n, "values": stat.values}


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def cell(value: Any) -> str:
        return str(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |"]
    lines.append("|" + "|".join("---" for _ in header) + "|")
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


@dataclass
class Section:
    """One experiment's part of the report: markdown blocks in order and its JSON results."""

    name: str
    title: str
    blocks: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    cells: list[dict[str, Any]] = field(default_factory=list)

    def add(self, text: str) -> None:
        self.blocks.append(text)

    def table(self, caption: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
        self.blocks.append(f"**{caption}**\n\n{markdown_table(header, rows)}")


def cost_lines(cells: Sequence[dict[str, Any]]) -> list[str]:
    """Wall time, training throughput and the teacher's added cost of a section's cells."""
    computed = [c for c in cells if not c.get("reused_from")]
    wall = sum(c.get("wall_seconds", 0.0) for c in computed)
    lines = [
        f"- Wall time: {wall / 60:.1f} min over {len(computed)} computed cells "
        f"({len(cells) - len(computed)} reused from identical cells of other experiments)."
    ]
    by_method: dict[str, list[dict[str, Any]]] = {}
    for cell in cells:
        if cell.get("finetune"):
            by_method.setdefault(cell["spec"]["method"], []).append(cell["finetune"])
    for method, runs in sorted(by_method.items()):
        s_step = aggregate(r["s_per_step"] for r in runs)
        fps = aggregate(r["frames_per_s"] for r in runs)
        plbg = aggregate(r["plbg_seconds"] for r in runs)
        lines.append(
            f"- {method}: {s_step.text(3)} s/step, {fps.text(1)} training frames/s "
            f"(n={s_step.n}); PLBG masks {plbg.text(2)} s per cell"
        )
    if "vanilla" in by_method and "dadt" in by_method:
        added = (
            aggregate(r["s_per_step"] for r in by_method["dadt"]).mean
            - aggregate(r["s_per_step"] for r in by_method["vanilla"]).mean
        )
        lines.append(
            f"- Teacher's added cost: {added:+.3f} s/step (DADT s/step - vanilla s/step; both "
            "include the same validation passes), plus the PLBG masks above once per cell."
        )
    infer = aggregate(ev["frames_per_s"] for c in computed for ev in c.get("eval", {}).values())
    if infer.n:
        lines.append(f"- Inference during evaluation: {infer.text(1)} frames/s.")
    return lines


def command_lines(cells: Sequence[dict[str, Any]]) -> list[str]:
    commands = sorted({c.get("command") or "(not recorded)" for c in cells})
    return [f"    {c}" for c in commands]


def render(
    sections: Sequence[Section], protocol_rows: Sequence[tuple[str, str]], preface: Sequence[str]
) -> str:
    """The whole report: preface, protocol constants, then one part per experiment."""
    out = ["# DADT experiments: results", "", *preface, ""]
    out += ["## Protocol", "", markdown_table(("constant", "value"), protocol_rows), ""]
    for section in sections:
        out += [f"## {section.title}", ""]
        for block in section.blocks:
            out += [block, ""]
        if section.cells:
            out += ["Made by:", "", *command_lines(section.cells), ""]
            out += cost_lines(section.cells) + [""]
    return "\n".join(out).rstrip() + "\n"
