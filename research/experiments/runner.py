"""Run experiments by name into ``DIR`` and (re)write ``DIR/report.md`` and ``DIR/results.json``.

``DIR/protocols.json`` records the protocol each experiment last ran with, so the report (and
``dadt experiment report``) rebuilds every table from the stored cells alone. Several worker
processes may share ``DIR``: each takes the next cell no other worker has claimed
(:mod:`~research.experiments.claims`); cells are written atomically and ``protocols.json``
is updated under a file lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from research.experiments import studies as _studies  # noqa: F401  (registers them all)
from research.experiments.cells import (
    CellRunner,
    CellSpec,
    CellStore,
    atomic_write_json,
    rules_current,
)
from research.experiments.claims import Claims
from research.experiments.protocol import (
    REAL_BLOCK,
    SOURCE_BEAMS,
    VAL_FRACTION,
    WHOLE_PART,
    Protocol,
)
from research.experiments.registry import experiments
from research.experiments.report import render

ORDER = tuple(experiments())  # by registered position; run_experiments reads the registry anew
NAMES = (*ORDER, "all")
PROTOCOLS_FILE = "protocols.json"
TARGETS_FILE = "targets.json"
QUICK_SOURCE = "quick_source.pt"


def quick_source(out_dir: Path) -> Path:
    """A tiny randomly initialised detector (seeded, made once): quick mode's default source."""
    import torch

    from dadt_ros.models.checkpoint import save_checkpoint
    from dadt_ros.models.detector import build_detector
    from dadt_ros.train.synthetic import tiny_model_config

    path = out_dir / QUICK_SOURCE
    if not path.is_file():
        with torch.random.fork_rng():
            torch.manual_seed(0)
            model = build_detector(tiny_model_config())
        config = {"model": tiny_model_config(), "train": {"augment": {"flip_y": True}}}
        summary = {"note": "random weights: quick mode checks the plumbing, not accuracy"}
        save_checkpoint(path, model, config=config, sensor="pandar40", data_summary=summary)
    return path


def resolve_source(init: str | Path | None, protocol: Protocol, out_dir: Path) -> Path:
    from dadt_ros.models.pretrained import default_checkpoint_path

    if init is not None:
        path = Path(init)
        if not path.is_file():
            raise FileNotFoundError(f"--init {path} not found")
        return path
    return quick_source(out_dir) if protocol.quick else default_checkpoint_path()


def _load_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


def run_experiments(
    names: Sequence[str],
    out_dir: str | Path,
    protocol: Protocol,
    init: str | Path | None = None,
    *,
    force: bool = False,
    keep_checkpoints: bool = False,
    progress: bool = True,
    command: str = "",
    log: Callable[[str], None] | None = None,
    worker: tuple[int, int] | None = None,
    frame_counts: Sequence[int] | None = None,
) -> tuple[Path, CellRunner]:
    """Run ``names`` (``all`` = every registered experiment, in order); returns the report path and
    the runner (its ``finetunes`` counts the finetunes this call ran). ``worker=(i, n)``: this is
    worker ``i`` of ``n`` sharing ``out_dir``; it skips cells another live worker holds, an
    experiment is "done" once all ``n`` have passed it, and only worker 0 draws figures.
    ``frame_counts``: run only the finetuning cells of these frame counts (and those training on
    a whole part, and the direct-transfer rows); the others stay pending in the report, and a
    later run without the filter computes just them."""
    registered = experiments()
    known = (*registered, "all")
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise ValueError(f"unknown experiment(s) {unknown}; choose from {list(known)}")
    if worker is not None and not (worker[1] >= 1 and 0 <= worker[0] < worker[1]):
        raise ValueError(f"worker must be (i, n) with 0 <= i < n, got {worker}")
    selected = tuple(n for n in registered if "all" in names or n in names)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    source = resolve_source(init, protocol, out_dir)
    runner = CellRunner(
        out_dir,
        protocol,
        source,
        force=force,
        keep_checkpoints=keep_checkpoints,
        progress=progress,
        command=command,
        log=log,
        claims=Claims(out_dir / "claims") if worker else None,
    )
    index, count = worker or (0, 1)
    for name in selected:
        experiment = registered[name]
        _mark(out_dir, name, protocol, index, count, finished=False)
        try:
            runner.run(only_frames(experiment.plan(protocol), frame_counts))
            if experiment.after_cells is not None and index == 0:
                experiment.after_cells(runner, protocol, out_dir, force)
            _mark(out_dir, name, protocol, index, count, finished=True)
        except FileNotFoundError as error:
            if not experiment.skip_without_data or len(selected) == 1:
                raise
            runner.log(f"{name}: skipped ({error})")
            _mark(out_dir, name, protocol, index, count, True, f"skipped: {error}")
        with _locked(out_dir):
            _save_targets(out_dir, runner)
            write_report(out_dir)  # after every experiment, so a long run shows its progress
    work = out_dir / "work"
    if work.is_dir() and not any(work.iterdir()):
        with contextlib.suppress(OSError):  # another worker may have just started a cell
            work.rmdir()
    return out_dir / "report.md", runner


def only_frames(plan: Sequence[CellSpec], counts: Sequence[int] | None) -> list[CellSpec]:
    """The cells of ``plan`` that :func:`run_experiments`' ``frame_counts`` keeps."""
    if counts is None:
        return list(plan)
    return [s for s in plan if s.method is None or s.frames == WHOLE_PART or s.frames in counts]


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """An exclusive lock on ``out_dir`` between processes sharing it (released on exit)."""
    with open(out_dir / ".lock", "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _mark(
    out_dir: Path,
    name: str,
    protocol: Protocol,
    worker: int,
    workers: int,
    finished: bool,
    skipped: str | None = None,
) -> None:
    """Record in ``protocols.json`` that ``worker`` starts ``name`` with ``protocol`` or has
    finished it; "done" once every worker has."""
    with _locked(out_dir):
        protocols = _load_json(out_dir / PROTOCOLS_FILE)
        wanted = json.loads(json.dumps(protocol.to_json()))
        entry = protocols.get(name)
        if entry is None or entry.get("protocol") != wanted or entry.get("workers") != workers:
            entry = {
                "protocol": wanted,
                "status": "running",
                "workers": workers,
                "workers_done": [],
            }
        others = {w for w in entry.get("workers_done", []) if w != worker}
        entry["workers_done"] = sorted(others | {worker} if finished else others)
        done = len(entry["workers_done"])
        if skipped:
            entry["status"] = skipped
        elif done == workers:
            entry["status"] = "done"
        else:
            entry["status"] = "running" + (f" ({done} of {workers} workers done)" if done else "")
        protocols[name] = entry
        atomic_write_json(out_dir / PROTOCOLS_FILE, protocols)


def _save_targets(out_dir: Path, runner: CellRunner) -> None:
    info = _load_json(out_dir / TARGETS_FILE)
    for name, data in runner.loaded_targets.items():
        info[name] = {
            "roots": data.roots,
            "class_counts": data.class_counts,
            "pool_frames": len(data.pool),
            "eval_frames": len(data.evaluation),
        }
    atomic_write_json(out_dir / TARGETS_FILE, info)


def fresh_cells(cells: dict[str, dict], protocol: Protocol) -> dict[str, dict]:
    """Cells made under this protocol's budget and today's training rules (older ones wait to
    be recomputed)."""
    wanted = {"steps": protocol.steps, "batch_size": protocol.batch_size, "quick": protocol.quick}
    return {
        k: c
        for k, c in cells.items()
        if all(c.get("protocol", {}).get(key) == v for key, v in wanted.items())
        and rules_current(c)
    }


def protocol_rows(protocol: Protocol) -> list[tuple[str, str]]:
    p = protocol
    rows = [
        ("mode", "quick (plumbing check: the numbers mean nothing)" if p.quick else "full"),
        ("seeds", ", ".join(map(str, p.seeds))),
        ("optimiser steps per run / batch size", f"{p.steps} / {p.batch_size}"),
        (
            "validations per run (best kept)",
            f"{p.validations}, on {VAL_FRACTION:.0%} of the frames",
        ),
        ("evaluation in camera 2's view", str(p.eval_in_camera_view)),
        (
            "PLBG (teacher's cloud)",
            "the target beams nearest the source sensor's elevations (its profile, from the "
            f"checkpoint); the ablation's even rule keeps {SOURCE_BEAMS} evenly spaced beams",
        ),
    ]
    for t in p.targets:
        if t.kind == "sim":
            where = (
                f"sim {t.sensor}, location shift {t.location_shift}; pool {t.pool_frames} frames "
                f"(seed {t.pool_seed}), evaluation {t.eval_frames} frames (seed {t.eval_seed})"
            )
        elif t.test_split:
            where = (
                f"real KITTI 0005 ({t.sensor}), camera view; finetunes on every shared train "
                "frame (0-131), scored on the test split (frames 132-153) only"
            )
        elif t.folds:
            where = (
                f"real KITTI 0005 ({t.sensor}), camera view; fold {t.fold} of {t.folds} by time "
                f"(Car frames and the others each cut into {t.folds} runs; guard {t.guard} "
                "frames); finetunes on its whole finetune part"
            )
        else:
            count = "all" if p.real_eval_frames is None else f"last {p.real_eval_frames}"
            where = (
                f"real KITTI 0005 ({t.sensor}), camera view; blocks of {REAL_BLOCK}: even "
                f"finetune, odd evaluate ({count} of them)"
            )
        rows.append(
            (
                f"target {t.name}",
                f"{where}; metrics {'/'.join(t.metrics)}; frames {t.frame_counts}; "
                f"classes {', '.join(t.classes)}",
            )
        )
    rows += [
        ("ablation", f"{p.ablation_target}, {p.ablation_frames} frames"),
        ("lambdas", f"{p.lambda_target}, {p.lambda_frames} frames, lambda 1 / 0.3 / 0.1"),
        (
            "height",
            f"{', '.join(p.height_targets)}; sim frames {p.height_frames}; teacher moved to the "
            "source sensor's mounting height (target's estimated from the finetune frames)",
        ),
        (
            "continual",
            f"A {p.continual_a} -> B {p.continual_b}, {p.continual_frames} frames, "
            f"EMA {p.continual_ema}",
        ),
        (
            "semi",
            f"{p.semi_target} pool {p.semi_pool_frames} (seed {p.semi_pool_seed}), "
            f"{p.semi_labelled} labelled, pseudo score >= {p.pseudo_score}",
        ),
        (
            "figures",
            f"UMAP {p.umap_target} @{p.umap_frames}; context {p.context_target} "
            f"@{p.context_frames}; beams {p.figure_beams}; {p.embedding}",
        ),
    ]
    return rows


def _preface(cells: dict[str, dict], protocols: dict[str, Any]) -> list[str]:
    sources = sorted(
        {(_shown_path(c["source"]["path"]), c["source"]["sha256"][:12]) for c in cells.values()}
    )
    lines = [
        "Reproduction of the experiments of *Domain Adaptive Distill-Tuning* (DADT) with this "
        "project's models and simulated/real targets; see docs/results/README.md for how it is "
        "made. Means ± sample std over seeds; a gap *exceeds the seeds' std* when it is larger "
        "than the larger std of the two rows compared. Where DADT does not beat vanilla the "
        "text under each table says so.",
        "",
        "Source model(s): " + "; ".join(f"`{p}` (sha256 {s}...)" for p, s in sources)
        if sources
        else "Source model: no cells yet.",
    ]
    if any(entry["protocol"].get("quick") for entry in protocols.values()):
        lines += ["", "**Quick mode**: a tiny model and a few steps; the numbers are not results."]
    skipped = {n: e["status"] for n, e in protocols.items() if e["status"].startswith("skipped")}
    for name, status in skipped.items():
        lines += ["", f"`{name}`: {status}"]
    return lines


def _shown_path(path: str) -> str:
    """``path`` relative to the working directory when it lies below it (reports are committed)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return path


def write_report(out_dir: str | Path) -> Path:
    """Rebuild ``report.md`` and ``results.json`` from the stored cells."""
    out_dir = Path(out_dir)
    protocols = _load_json(out_dir / PROTOCOLS_FILE)
    if not protocols:
        raise FileNotFoundError(f"{out_dir / PROTOCOLS_FILE} not found: no experiment ran there")
    all_cells = CellStore(out_dir).all()
    info = _load_json(out_dir / TARGETS_FILE)
    registered = experiments()
    # Each experiment's protocol, read once (in order; names no longer registered are left out).
    ran = {
        name: Protocol.from_json(protocols[name]["protocol"])
        for name in registered
        if name in protocols
    }
    sections, rows, used = [], [], []
    for name, protocol in ran.items():
        cells = fresh_cells(all_cells, protocol)
        section = registered[name].report_section(protocol, cells, out_dir, info)
        status = protocols[name]["status"]
        if status != "done":
            section.blocks.insert(0, f"*Status: {status}.*")
        sections.append(section)
        if protocol not in used:
            used.append(protocol)
            title = ", ".join(n for n, p in ran.items() if p == protocol)
            rows += [(f"**{title}**", "")] + protocol_rows(protocol)
    report = out_dir / "report.md"
    report.write_text(render(sections, rows, _preface(all_cells, protocols)))
    results = {
        "protocols": protocols,
        "targets": info,
        "experiments": {s.name: s.data for s in sections},
        "cells": {
            k: {
                "label": c.get("label"),
                "spec": c["spec"],
                "summary": {t: e["summary"] for t, e in c.get("eval", {}).items()},
                "finetune": {
                    key: c["finetune"].get(key)
                    for key in ("best_step", "steps", "s_per_step", "frames_per_s", "plbg_seconds")
                }
                if c.get("finetune")
                else None,
                "wall_seconds": c.get("wall_seconds"),
                "reused_from": c.get("reused_from"),
            }
            for k, c in all_cells.items()
        },
    }
    atomic_write_json(out_dir / "results.json", results)
    return report
