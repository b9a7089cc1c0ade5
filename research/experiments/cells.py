"""One cell of an experiment: finetune (or not) a model, evaluate it on held-out frames, and
store the result as ``DIR/cells/<key>.json``, written atomically when the cell finishes.

A cell is skipped when its file exists with the same ``spec_id`` (a hash of everything that
decides its result: spec, protocol sizes, source weights), so a run resumes cell by cell. A cell
whose spec_id equals another stored cell's (the ablation's "full" row is table1's DADT cell) is
copied from it instead of being trained again.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from dataclasses import fields as dataclass_fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dadt_ros.dadt.options import BY_NAME as OPTION_NAMES
from dadt_ros.data.frame import LabelledFrame
from research.experiments.claims import Claims
from research.experiments.protocol import (
    VAL_FRACTION,
    WHOLE_PART,
    Protocol,
    ProtocolError,
    Target,
)
from research.experiments.scoring import evaluate_on, pseudo_label
from research.experiments.targets import TargetData, load_target, semi_pool

#: Finetune options per variant name; both methods are otherwise identical.
VARIANTS: dict[str, dict[str, Any]] = {
    "vanilla": {"method": "vanilla"},
    "dadt": {"method": "dadt"},
    "no_plbg": {"method": "dadt", "plbg": False},
    "even_plbg": {"method": "dadt", "plbg_select": "even"},
    "dadt_lambda_0.3": {"method": "dadt", "lambda_o": 0.3, "lambda_c": 0.3},
    "dadt_lambda_0.1": {"method": "dadt", "lambda_o": 0.1, "lambda_c": 0.1},
    "no_lo": {"method": "dadt", "use_lo": False},
    "no_lc": {"method": "dadt", "use_lc": False},
    "dadt_height": {"method": "dadt", "teacher_height": "align"},
    # What a user gets from ``dadt finetune``: the pre-trained head and the tuner's own rules.
    "vanilla_keep": {"method": "vanilla", "head": "keep", "rules": "user"},
    "dadt_keep": {"method": "dadt", "head": "keep", "rules": "user", "teacher_height": "auto"},
    # The real protocol's candidates (issue 20): EMA of the weights, DADT's lighter weights.
    "vanilla_ema": {"method": "vanilla", "head": "keep", "rules": "user", "ema_decay": 0.99},
    "dadt_l03_ema": {
        "method": "dadt",
        "head": "keep",
        "rules": "user",
        "teacher_height": "auto",
        "lambda_o": 0.3,
        "lambda_c": 0.3,
        "ema_decay": 0.99,
    },
}


#: How the paper's protocol trains, whatever the tuner's defaults: a fixed step budget, the
#: best-scoring validated checkpoint, the points as the target's data gives them (real KITTI is
#: cropped to the camera's view when read, see ``Target.fov_only``).
PAPER_RULES: dict[str, Any] = {
    "checkpoint_rule": "best",
    "patience": 0,
    "time_budget_s": 0.0,
    "camera_view": "off",
    # pinned, so that a changed tuner default leaves the paper's rows as they were
    "lr": 2e-3,
    "weight_decay": 0.01,
}


@dataclass(frozen=True)
class CellSpec:
    """What one cell does. ``method`` None evaluates the ``init`` model as it is. ``init`` is
    ``"source"`` or the key of the cell whose model to start from; ``pool`` is ``"target"`` (the
    target's finetune pool) or ``"semi"`` (the semi-supervised pool); ``pseudo_from`` names the
    cell whose model pseudo-labels the pool frames outside the labelled sample."""

    experiment: str
    target: str
    variant: str
    frames: int
    seed: int
    method: str | None
    eval_targets: tuple[str, ...]
    plbg: bool = True
    plbg_select: str = "match"
    use_lo: bool = True
    use_lc: bool = True
    lambda_o: float = 1.0
    lambda_c: float = 1.0
    teacher_height: str = "off"
    ema_decay: float | None = None
    #: Objects of each class a finetuning scene is filled up to by copy-paste (0: off).
    copy_paste: int = 0
    #: Optimiser steps of this cell; None: the protocol's (``real_test`` runs the tuner's).
    steps: int | None = None
    lr: float | None = None  # None: the tuner's default peak learning rate
    head: str = "new"  # the paper's fresh head; "keep" starts from the init model's
    init: str = "source"
    pool: str = "target"
    pseudo_from: str | None = None
    label: str = ""
    keep_checkpoint: bool = False
    #: "paper": the paper's training rules (:data:`PAPER_RULES`); "user": the tuner's defaults,
    #: what ``dadt finetune`` does (early stopping, checkpoint rule, camera view).
    rules: str = "paper"

    @property
    def key(self) -> str:
        # a finetune on every frame of its part; a cell that does not finetune names 0 frames
        frames = "all" if self.frames == WHOLE_PART and self.method else self.frames
        return f"{self.experiment}__{self.target}__{self.variant}__n{frames}__s{self.seed}"


#: The CellSpec fields that are finetuning options, passed to the tuner as they are (steps:
#: resolved against the protocol's, see :meth:`CellRunner.finetune_config`).
SPEC_OPTIONS: tuple[str, ...] = tuple(
    f.name for f in dataclass_fields(CellSpec) if f.name in OPTION_NAMES and f.name != "steps"
)


#: CellSpec fields whose None means the tuner's own default (not passed to it then).
TUNER_DEFAULTED: tuple[str, ...] = ("lr",)

#: The tuner's defaults that "user"-rule cells take from it, as they were when the first of
#: those cells were computed. A default changed since then enters those cells' ids, so they
#: are recomputed rather than reused under a rule they did not train with.
USER_DEFAULTS_HASHED_FROM: dict[str, Any] = {
    "lr": 2e-3,
    "weight_decay": 0.01,
    "patience": 0,
    "time_budget_s": 0.0,
    "checkpoint_rule": "auto",
    "camera_view": "auto",
}


def user_defaults(head: str) -> dict[str, Any]:
    """The tuner's defaults now, of the options :data:`USER_DEFAULTS_HASHED_FROM` names, for a
    finetune whose head starts as ``head`` (the learning rate depends on it)."""
    from dadt_ros.dadt.options import BY_NAME, LR_BY_HEAD

    defaults = {name: BY_NAME[name].default for name in USER_DEFAULTS_HASHED_FROM}
    return {**defaults, "lr": LR_BY_HEAD[head]}


def training_rules(spec: CellSpec) -> dict[str, Any]:
    """The training rules ``spec`` trains under: the paper's or the tuner's defaults, with the
    options the spec gives itself (:data:`TUNER_DEFAULTED`)."""
    given = {name: getattr(spec, name) for name in TUNER_DEFAULTED}
    return resolved_rules(spec.rules, spec.head, given)


def resolved_rules(rules: str, head: str, given: Mapping[str, Any]) -> dict[str, Any]:
    base = PAPER_RULES if rules == "paper" else user_defaults(head)
    return {**base, **{name: v for name, v in given.items() if v is not None}}


def rules_changed(spec: CellSpec) -> dict[str, Any]:
    """The rules of :func:`training_rules` that differ from those every cell stored before
    they were recorded trained under (hashed into the id only then, so those ids stay)."""
    earlier = earlier_rules(spec.rules)
    return {name: v for name, v in training_rules(spec).items() if v != earlier[name]}


def earlier_rules(rules: str) -> dict[str, Any]:
    return PAPER_RULES if rules == "paper" else USER_DEFAULTS_HASHED_FROM


def rules_current(cell: dict[str, Any]) -> bool:
    """Whether a stored cell trained under the rules its spec resolves to now (a changed
    tuner default makes a user-rule cell stale: it waits to be recomputed). Read from the
    stored spec's fields, with :class:`CellSpec`'s defaults for those it lacks."""
    stored = cell.get("spec") or {}
    if stored.get("method") is None:
        return True  # nothing trained
    rules, head = stored.get("rules", "paper"), stored.get("head", "new")
    given = {name: stored.get(name) for name in TUNER_DEFAULTED}
    recorded = cell.get("training_rules")
    if not recorded:  # stored before the rules were: the earlier ones, with the spec's own
        recorded = {**earlier_rules(rules), **{k: v for k, v in given.items() if v is not None}}
    return recorded == resolved_rules(rules, head, given)


def variant_spec(
    experiment: str,
    target: str,
    variant: str,
    frames: int,
    seed: int,
    *,
    base: str | None = None,
    **extra: Any,
) -> CellSpec:
    """A finetuning cell with the options of :data:`VARIANTS` ``[base or variant]``."""
    options = {**VARIANTS[base or variant], **extra}
    options.setdefault("eval_targets", (target,))
    return CellSpec(experiment, target, variant, frames, seed, **options)


def target_identity(target: Target) -> dict[str, Any]:
    """What of a target decides a cell's result; the fold fields only where it is a fold, so
    the cells computed before folds existed keep their ids."""
    fields = asdict(target)
    if not target.folds:
        for key in ("folds", "fold", "guard"):
            fields.pop(key)
    if not target.test_split:
        fields.pop("test_split")  # added later: the other targets' ids stay
    return fields


#: A list holding only numbers, as ``json.dumps(indent=...)`` spreads it over one line each.
_NUMBER_LIST = re.compile(r"\[\s+([-+0-9.eE,\s]+?)\s+\]")


def atomic_write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON with every list of numbers on one line (a cell's stored boxes
    stay a few lines each), written so that a reader (or a resumed run) never sees half of it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    text = json.dumps(data, indent=1, default=_plain)
    tmp.write_text(_NUMBER_LIST.sub(lambda m: "[" + " ".join(m.group(1).split()) + "]", text))
    tmp.replace(path)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class CellStore:
    """``DIR/cells/<key>.json`` and the kept checkpoints ``DIR/checkpoints/<key>.pt``."""

    def __init__(self, out_dir: str | Path) -> None:
        self.out_dir = Path(out_dir)
        self.cells_dir = self.out_dir / "cells"
        self.checkpoints_dir = self.out_dir / "checkpoints"
        self._originals: dict[str, str] | None = None

    def path(self, key: str) -> Path:
        return self.cells_dir / f"{key}.json"

    def checkpoint(self, key: str) -> Path:
        return self.checkpoints_dir / f"{key}.pt"

    def load(self, key: str) -> dict[str, Any] | None:
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            return None  # an unreadable cell is recomputed

    def all(self) -> dict[str, dict[str, Any]]:
        cells = {}
        for path in sorted(self.cells_dir.glob("*.json")):
            cell = self.load(path.stem)
            if cell is not None:
                cells[path.stem] = cell
        return cells

    def find_same(self, spec_id: str, exclude: str) -> dict[str, Any] | None:
        """A computed (not itself copied) cell of another key with this ``spec_id``."""
        if self._originals is None:  # read every cell once, then keep the index up to date
            self._originals = {}
            for key, cell in self.all().items():
                if not cell.get("reused_from"):
                    self._originals.setdefault(cell.get("spec_id"), key)
        key = self._originals.get(spec_id)
        return self.load(key) if key is not None and key != exclude else None

    def save(self, cell: dict[str, Any]) -> None:
        atomic_write_json(self.path(cell["key"]), cell)
        if self._originals is not None and not cell.get("reused_from"):
            self._originals[cell["spec_id"]] = cell["key"]


# ---------------------------------------------------------------------------------------------
# Running cells


def split_frames_for(frames: Sequence[LabelledFrame], seed: int) -> tuple[list, list]:
    from dadt_ros.dadt.tuner import split_frames

    return split_frames(frames, VAL_FRACTION, seed)


class CellRunner:
    """Runs cells in order against one store; ``source`` is the pre-trained checkpoint path."""

    def __init__(
        self,
        out_dir: str | Path,
        protocol: Protocol,
        source: str | Path,
        *,
        force: bool = False,
        keep_checkpoints: bool = False,
        progress: bool = True,
        command: str = "",
        log: Callable[[str], None] | None = None,
        claims: Claims | None = None,
    ) -> None:
        from tqdm import tqdm

        from dadt_ros.models.checkpoint import load_checkpoint

        self.store = CellStore(out_dir)
        self.protocol = protocol
        self.source_path = Path(source)
        self.source = load_checkpoint(self.source_path)
        self.force = force
        self.keep_checkpoints = keep_checkpoints
        self.progress = progress
        self.command = command
        self.log = log or tqdm.write  # keeps the progress bar below the printed results
        self.specs: dict[str, CellSpec] = {}
        self.done_now: set[str] = set()
        self.loaded_targets: dict[str, TargetData] = {}
        self._semi_pool: Sequence[LabelledFrame] | None = None
        self.finetunes = 0
        self.claims = claims  # set: other workers share the store; skip cells they hold
        self.claim_poll_s = 10.0
        self.left_to_others: list[str] = []

    # -- data --------------------------------------------------------------------------------

    def target_data(self, name: str) -> TargetData:
        if name not in self.loaded_targets:
            data = load_target(self.protocol, name, self.progress)
            self.loaded_targets[name] = data
            for part, counts in data.class_counts.items():
                objects = ", ".join(f"{k} {v}" for k, v in counts.items())
                self.log(f"{name} {part}: {len(getattr(data, part))} frames; {objects}")
        return self.loaded_targets[name]

    def pool(self, spec: CellSpec) -> Sequence[LabelledFrame]:
        if spec.pool == "semi":
            if self._semi_pool is None:
                self._semi_pool = semi_pool(self.protocol, self.progress)
            return self._semi_pool
        return self.target_data(spec.target).pool

    # -- identity ----------------------------------------------------------------------------

    def spec_id(self, spec: CellSpec) -> str:
        p = self.protocol
        fields = asdict(spec)
        for key in ("experiment", "label", "keep_checkpoint"):
            fields.pop(key)
        defaults = (
            ("lambda_o", 1.0),
            ("lambda_c", 1.0),
            ("teacher_height", "off"),
            ("rules", "paper"),
            ("copy_paste", 0),
            ("steps", None),
        )
        for key, default in defaults:
            if fields[key] == default:  # added later: at their default, hashes stay
                fields.pop(key)
        fields["new_head"] = fields.pop("head") == "new"  # hashed under its former name
        for name in TUNER_DEFAULTED:
            fields.pop(name)  # hashed as resolved, below
        changed = rules_changed(spec)
        if changed:
            fields["training_rules"] = changed
        names = {spec.target, *spec.eval_targets}
        decided_by = {
            "spec": fields,
            "source": self.source[1].weights_sha256,
            "steps": spec.steps or p.steps,
            "batch_size": p.batch_size,
            "validations": p.validations,
            "val_fraction": VAL_FRACTION,
            "eval_in_camera_view": p.eval_in_camera_view,
            "targets": [target_identity(p.target(n)) for n in sorted(names)],
            "real_eval_frames": p.real_eval_frames,
        }
        if spec.pool == "semi":
            decided_by["semi"] = [p.semi_pool_frames, p.semi_pool_seed, p.pseudo_score]
        for dependency in (spec.init, spec.pseudo_from):
            if dependency not in (None, "source"):
                decided_by[dependency] = self.spec_id(self.specs[dependency])
        text = json.dumps(decided_by, sort_keys=True, default=_plain)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    # -- the loop ----------------------------------------------------------------------------

    def run(self, plan: Sequence[CellSpec]) -> dict[str, dict[str, Any]]:
        """Every cell of ``plan`` (dependencies first), skipping the finished ones."""
        from tqdm import tqdm

        for spec in plan:
            self.specs.setdefault(spec.key, spec)
        results = {}
        bar = tqdm(plan, unit="cell", desc="cells", disable=not self.progress)
        for spec in bar:
            bar.set_postfix_str(spec.key[-40:])
            if self.claims is None:
                results[spec.key] = self.ensure(spec)
                continue
            with self.claims.hold(spec.key) as held:
                if held:
                    results[spec.key] = self.ensure(spec)
                else:
                    self.left_to_others.append(spec.key)
        bar.close()
        return results

    def ensure(self, spec: CellSpec, need_checkpoint: bool = False) -> dict[str, Any]:
        self.specs.setdefault(spec.key, spec)
        spec_id = self.spec_id(spec)
        needs_file = need_checkpoint or spec.keep_checkpoint
        has_file = self.store.checkpoint(spec.key).is_file()
        cell = self.store.load(spec.key)
        finished = spec.key in self.done_now or (not self.force and (has_file or not needs_file))
        if cell is not None and cell.get("spec_id") == spec_id and finished:
            return cell
        if not self.force:
            twin = self.store.find_same(spec_id, exclude=spec.key)
            twin_file = twin and self.store.checkpoint(twin["key"])
            if twin is not None and (not needs_file or twin_file.is_file()):
                return self.copy_twin(spec, spec_id, twin)
        return self.compute(spec, spec_id)

    def copy_twin(self, spec: CellSpec, spec_id: str, twin: dict[str, Any]) -> dict[str, Any]:
        cell = {**twin, "key": spec.key, "experiment": spec.experiment, "label": spec.label}
        cell.update(spec=asdict(spec), spec_id=spec_id, reused_from=twin["key"])
        source = self.store.checkpoint(twin["key"])
        if source.is_file() and (spec.keep_checkpoint or self.keep_checkpoints):
            self.store.checkpoints_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, self.store.checkpoint(spec.key))
        self.store.save(cell)
        self.done_now.add(spec.key)
        self.log(f"{spec.key}: same as {twin['key']} (reused)")
        return cell

    def model_of(self, key: str) -> tuple[Any, Any]:
        from dadt_ros.models.checkpoint import load_checkpoint

        if key == "source":
            return self.source
        if key not in self.specs:
            raise ProtocolError(f"cell {key} is needed but not in the plan")
        while not self.store.checkpoint(key).is_file():
            if self.claims is None:
                self.ensure(self.specs[key], need_checkpoint=True)
                break
            # A dependency another worker is computing: wait for it rather than train it twice.
            with self.claims.hold(key) as held:
                if held:
                    self.ensure(self.specs[key], need_checkpoint=True)
                    break
            time.sleep(self.claim_poll_s)
        return load_checkpoint(self.store.checkpoint(key))

    def training_frames(self, spec: CellSpec) -> tuple[list, list, list, dict[str, Any] | None]:
        """(labelled train, validation, pseudo-labelled, pseudo-label stats) frames of a
        finetuning cell; validation frames are always truly labelled."""
        from research.experiments.protocol import sample_positions

        pool = self.pool(spec)
        count = len(pool) if spec.frames == WHOLE_PART else spec.frames
        positions = sample_positions(len(pool), count, spec.seed)
        train, val = split_frames_for([pool[i] for i in positions], spec.seed)
        if spec.pseudo_from is None:
            return train, val, [], None
        labeller, _ = self.model_of(spec.pseudo_from)
        chosen = set(positions)
        unlabelled = [pool[i] for i in range(len(pool)) if i not in chosen]
        classes = self.target_data(spec.target).target.classes
        pseudo, stats = pseudo_label(
            labeller,
            unlabelled,
            self.protocol.pseudo_score,
            classes,
            in_view=self.protocol.eval_in_camera_view,
        )
        return train, val, pseudo, stats

    def finetune_config(self, spec: CellSpec) -> Any:
        """The spec's finetuning options (its fields named as in :mod:`dadt_ros.dadt.options`),
        the protocol's and the target's, and the paper's checkpoint rules (:data:`PAPER_RULES`)."""
        from dadt_ros.dadt.tuner import FinetuneConfig

        target = self.target_data(spec.target).target
        options = {name: getattr(spec, name) for name in SPEC_OPTIONS}
        options = {
            name: v for name, v in options.items() if v is not None or name not in TUNER_DEFAULTED
        }
        if spec.rules == "paper":
            options = {**PAPER_RULES, **options}
        return FinetuneConfig(
            **options,
            source_beams=target.source_beams,
            steps=spec.steps or self.protocol.steps,
            batch_size=self.protocol.batch_size,
            val_fraction=VAL_FRACTION,
            validations=self.protocol.validations,
            metric=target.metrics[0],
            # Real KITTI is cropped to the camera's view when read; simulated targets train on
            # the whole cloud, as the source model was pre-trained (-1: its config's value).
            fov_deg=None if target.fov_only else -1.0,
        )

    def height_shifted(self, model: Any, sensor: str, spec: CellSpec) -> tuple[Any, float]:
        """``model`` fed clouds moved by the target's mounting height (estimated from its pool
        frames, never the evaluation frames) minus ``sensor``'s profile height."""
        from dadt_ros.beams.mounting import HeightShiftedModel, estimate_mount_height
        from dadt_ros.sensors import PROFILES

        pool = self.pool(spec)
        target_height = estimate_mount_height(pool[i].points for i in range(len(pool)))
        shift = target_height - PROFILES[sensor].mount_height
        return HeightShiftedModel(model, shift), shift

    def compute(self, spec: CellSpec, spec_id: str) -> dict[str, Any]:
        from dadt_ros.dadt import tuner
        from dadt_ros.models.checkpoint import load_checkpoint

        started = time.perf_counter()
        work = self.store.out_dir / "work" / f"{spec.key}.{os.getpid()}"  # one per worker
        shutil.rmtree(work, ignore_errors=True)
        cell: dict[str, Any] = {
            "key": spec.key,
            "experiment": spec.experiment,
            "label": spec.label,
            "spec": asdict(spec),
            "spec_id": spec_id,
            "training_rules": training_rules(spec),
            "reused_from": None,
            "source": {"path": str(self.source_path), "sha256": self.source[1].weights_sha256},
            "train": None,
            "finetune": None,
            "pseudo": None,
            "protocol": {
                "steps": self.protocol.steps,
                "batch_size": self.protocol.batch_size,
                "validations": self.protocol.validations,
                "quick": self.protocol.quick,
            },
        }
        init = self.model_of(spec.init)
        if spec.method is None:
            model = init[0]
            checkpoint = None
            if spec.teacher_height == "align":  # the model shown the clouds from its own height
                model, cell["eval_z_shift"] = self.height_shifted(model, init[1].sensor, spec)
        else:
            train, val, pseudo, pseudo_stats = self.training_frames(spec)
            labelled = [*train, *val]
            names = Counter(str(n) for f in labelled for n in f.names)
            cell["train"] = {
                "frames": len(labelled),
                "train_ids": [f.frame_id for f in train],
                "val_ids": [f.frame_id for f in val],
                "objects": dict(sorted(names.items())),
                "frames_with_car": sum("Car" in set(map(str, f.names)) for f in labelled),
                "pseudo_frames": len(pseudo),
            }
            cell["pseudo"] = pseudo_stats
            result = tuner.finetune(
                init,
                train + pseudo,
                self.finetune_config(spec),
                work,
                val_frames=val,
                progress=False,
            )
            self.finetunes += 1
            steps = max(1, round(result.steps_per_s * result.seconds))
            cell["finetune"] = {
                **{k: v for k, v in result.to_json().items() if k != "checkpoint"},
                "steps": steps,
                "s_per_step": result.seconds / steps,
            }
            model, _ = load_checkpoint(result.checkpoint)
            checkpoint = result.checkpoint
        fov = self.protocol.eval_in_camera_view
        cell["eval"] = {
            name: evaluate_on(model, self.target_data(name), fov) for name in spec.eval_targets
        }
        cell["checkpoint"] = None
        if checkpoint is not None and (spec.keep_checkpoint or self.keep_checkpoints):
            kept = self.store.checkpoint(spec.key)
            kept.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(checkpoint), kept)
            cell["checkpoint"] = str(kept.relative_to(self.store.out_dir))
        shutil.rmtree(work, ignore_errors=True)  # trainer checkpoints: disk, not results
        cell["wall_seconds"] = time.perf_counter() - started
        cell["command"] = self.command
        cell["finished_at"] = datetime.now(UTC).isoformat(timespec="seconds")
        self.store.save(cell)
        self.done_now.add(spec.key)
        self.log(describe_cell(cell))
        return cell


def headline(cell: dict[str, Any], target: str | None = None) -> tuple[str, float | None]:
    """The cell's main number on ``target`` (default: its first evaluation target)."""
    target = target or cell["spec"]["eval_targets"][0]
    summary = cell["eval"][target]["summary"]
    for name in ("waymo_ap_l1_mean", "kitti_3d_mod_map"):
        if name in summary:
            return name, summary[name]
    return "", None


def describe_cell(cell: dict[str, Any]) -> str:
    parts = []
    for target in cell["spec"]["eval_targets"]:
        name, value = headline(cell, target)
        shown = "n/a" if value is None else f"{value:.2f}"
        parts.append(f"{target} {name}={shown}")
    tuned = cell.get("finetune")
    extra = f", best step {tuned['best_step']}" if tuned else ""
    return f"{cell['key']}: {'; '.join(parts)} ({cell['wall_seconds']:.0f} s{extra})"
