"""Few-shot finetuning of a pre-trained detector on labelled target frames: vanilla or DADT.

Both methods start the student from the pre-trained backbone; its head starts from the
pre-trained head (``head="keep"``, the default: classes the checkpoint knows keep their weights,
others start fresh) or from a new, randomly initialised one (``head="new"``, the paper's section
III-A). DADT adds a frozen teacher backbone fed the target cloud resampled to the source sensor's
beam count (PLBG), optionally also moved to the source sensor's mounting height
(``teacher_height``), and the BEV similarity losses (:mod:`dadt_ros.dadt.objective`).

A run validates on a held-out part of the frames a few times and keeps the best-scoring
checkpoint, or the last one when fewer than five frames validate (``checkpoint_rule``). It stops
after ``steps`` optimiser steps, at its wall-time budget (``time_budget_s``) or when
``patience`` validations in a row did not improve. Real KITTI frames (calibration, no simulator
metadata) are trained and validated inside camera 2's view, where KITTI labels objects
(``camera_view``). The options and their defaults are in :mod:`dadt_ros.dadt.options`.
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dadt_ros.beams import pseudo_low_beam
from dadt_ros.compute.device import choose_device
from dadt_ros.dadt.objective import DadtLoss, DadtWeights, bev_geometry
from dadt_ros.dadt.options import (  # noqa: F401  (the enums are re-exported for callers)
    METHODS,
    PLBG_SELECTIONS,
    TEACHER_HEIGHTS,
    TINY_VALIDATION_FRAMES,
    FinetuneOptions,
)
from dadt_ros.dadt.student import student_model
from dadt_ros.dadt.teacher import frozen_teacher
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.kitti import DEFAULT_IMAGE_SIZE, fov_mask, is_real_kitti
from dadt_ros.models.checkpoint import CheckpointMeta, load_checkpoint, save_checkpoint
from dadt_ros.models.detector import Detector
from dadt_ros.train import DetectionDataset, DetectionLoss, TrainConfig, Trainer
from dadt_ros.train.dataset import AugmentConfig

_LOG = logging.getLogger(__name__)


@dataclass
class FinetuneConfig(FinetuneOptions):
    """How to finetune: the options of :mod:`dadt_ros.dadt.options` (validated there on
    construction). ``steps`` is an optimiser-step budget, so runs of different frame counts cost
    the same; ``val_fraction`` of the frames (at least one) is held out to choose the checkpoint.
    ``ema_decay`` keeps an exponential moving average of the weights and validates that
    instead (the paper's continual setting)."""

    @property
    def weights(self) -> DadtWeights:
        """The DADT loss weights this method trains with (all off for vanilla)."""
        dadt = self.method == "dadt"
        return DadtWeights(
            lambda_c=self.lambda_c,
            lambda_o=self.lambda_o,
            use_lc=dadt and self.use_lc,
            use_lo=dadt and self.use_lo,
        )


@dataclass
class FinetuneResult:
    """What a finetune run produced: the checkpoint, the chosen step and its scores."""

    checkpoint: Path
    best_step: int
    val_score: float
    history: list[dict[str, Any]]
    seconds: float
    steps_per_s: float
    frames_per_s: float
    plbg_seconds: float
    teacher_z_shift: float = 0.0
    kept: str = "best"  # which checkpoint was kept: best or last validated (dadt finetune: start)
    stopped: str = "steps"  # why training ended: steps, time_budget or patience
    camera_view: bool = False  # trained and validated inside camera 2's view only
    fresh_classes: list[str] = field(default_factory=list)  # classes whose head rows are new
    #: The validation score of the model the run started from, on the same frames: what
    #: ``dadt finetune``'s gate compares the kept checkpoint with (None: nothing validated).
    start_val_score: float | None = None
    #: The student started as ``init`` itself (its head, all its classes): then
    #: ``start_val_score`` is the score of ``init``, and the gates need not score it again.
    start_is_init: bool = False

    def to_json(self) -> dict[str, Any]:
        """The result as JSON-ready values (paths as strings)."""
        out = asdict(self)
        out["checkpoint"] = str(self.checkpoint)
        return out


def split_frames(
    frames: Sequence[LabelledFrame], val_fraction: float, seed: int
) -> tuple[list[LabelledFrame], list[LabelledFrame]]:
    """A seeded random hold-out of ``val_fraction`` of the frames (at least one when asked)."""
    order = np.random.default_rng(seed).permutation(len(frames))
    n_val = 0 if val_fraction == 0 else max(1, round(val_fraction * len(frames)))
    if len(frames) - n_val < 1:
        raise ValueError(f"{len(frames)} frames leave none to train on after validation")
    val = [frames[i] for i in sorted(order[:n_val])]
    train = [frames[i] for i in sorted(order[n_val:])]
    return train, val


def with_teacher_mask(frame: LabelledFrame, mask: np.ndarray) -> LabelledFrame:
    """The frame with a 5th point column: 1 where the teacher keeps the point."""
    out = frame.select(np.ones(len(frame.boxes), dtype=bool))
    out.points = np.hstack([frame.points[:, :4], mask.astype(np.float32)[:, None]])
    return out


def source_elevations(config: FinetuneConfig, checkpoint_sensor: str) -> tuple[float, ...] | None:
    """The source sensor's beam elevations (degrees) that ``match`` PLBG keeps; None: keep
    ``source_beams`` evenly (``even``, or ``auto`` for a sensor without a profile)."""
    if config.plbg_select == "even":
        return None
    from dadt_ros.sensors import PROFILES

    sensor = config.source_sensor or checkpoint_sensor
    if sensor not in PROFILES and config.plbg_select == "auto":
        return None
    if sensor not in PROFILES:
        raise ValueError(
            f"PLBG 'match' needs the source sensor's elevation table, but {sensor!r} is not one "
            f"of {sorted(PROFILES)}: pass source_sensor, or plbg_select='even' with source_beams"
        )
    return PROFILES[sensor].elevations_deg


def teacher_z_shift(
    config: FinetuneConfig, frames: Sequence[LabelledFrame], checkpoint_sensor: str
) -> float:
    """Metres to add to the teacher's z (0 unless DADT with ``teacher_height`` align, or auto
    where it can): the target sensor's height above the road minus the source sensor's."""
    if config.method != "dadt" or config.teacher_height == "off":
        return 0.0
    from dadt_ros.beams import BeamError
    from dadt_ros.beams.mounting import estimate_mount_height
    from dadt_ros.sensors import PROFILES

    sensor = config.source_sensor or checkpoint_sensor
    auto = config.teacher_height == "auto"
    if sensor not in PROFILES and auto:
        return 0.0
    if sensor not in PROFILES:
        raise ValueError(
            f"teacher_height 'align' needs the source sensor's mounting height, but {sensor!r} "
            f"is not one of {sorted(PROFILES)}: pass source_sensor"
        )
    target = config.target_mount_height
    if target is None:
        try:
            target = estimate_mount_height(f.points for f in frames)
        except BeamError:
            if auto:  # no road to measure (e.g. indoors): leave the teacher where it is
                return 0.0
            raise
    return float(target - PROFILES[sensor].mount_height)


def teacher_masks(
    frames: Sequence[LabelledFrame],
    config: FinetuneConfig,
    elevations_deg: Sequence[float] | None = None,
) -> tuple[list[LabelledFrame], float]:
    """Attach the PLBG keep-mask to every frame (all ones without PLBG); returns the seconds
    spent. ``elevations_deg`` given: keep the beams nearest them, else ``source_beams`` evenly."""
    started = time.perf_counter()
    out = []
    for frame in frames:
        if config.method == "dadt" and config.plbg:
            if elevations_deg is not None:
                selection = {"source_elevations_deg": elevations_deg}
            else:
                selection = {"target_beams": config.source_beams}
            mask = pseudo_low_beam(frame.points, ring=frame.ring, **selection).mask
        else:
            mask = np.ones(len(frame.points), dtype=bool)
        out.append(with_teacher_mask(frame, mask))
    return out, time.perf_counter() - started


def in_camera_view(frames: Sequence[LabelledFrame]) -> list[LabelledFrame]:
    """The frames with only their points inside camera 2's view (they need KITTI calibration)."""
    out = []
    for frame in frames:
        calib = frame.meta.get("calib")
        if calib is None:
            raise ValueError(
                f"camera_view 'on' needs KITTI calibration, but frame {frame.frame_id} has none"
            )
        keep = fov_mask(frame.points, calib, frame.meta.get("image_size", DEFAULT_IMAGE_SIZE))
        cropped = frame.select(np.ones(len(frame.boxes), dtype=bool))
        cropped.points = np.ascontiguousarray(frame.points[keep])
        cropped.ring = None if frame.ring is None else frame.ring[keep]
        out.append(cropped)
    return out


def uses_camera_view(config: FinetuneConfig, frames: Sequence[LabelledFrame]) -> bool:
    """``camera_view`` resolved: ``auto`` is on when every frame is real KITTI."""
    if config.camera_view != "auto":
        return config.camera_view == "on"
    return bool(frames) and all(is_real_kitti(frame) for frame in frames)


def copy_paste_augment(
    augment: dict[str, Any] | None, copy_paste: int, class_names: Sequence[str]
) -> dict[str, Any]:
    """The finetune's augmentation: the pre-training's (or the config's) without its own
    ground-truth sampling, whose counts were set for thousands of source frames; with
    ``copy_paste`` > 0, sampling from the finetuning frames themselves, every trained class
    filled up to ``copy_paste`` objects a scene (:class:`dadt_ros.train.augment.GroundTruthSampler`:
    BEV-overlap check, the scene's points inside a pasted box removed)."""
    out = dict(augment or {})
    out.pop("gt_sampling", None)
    if copy_paste > 0:
        out["gt_sampling"] = {name: int(copy_paste) for name in class_names}
    return out


def keeps_last(config: FinetuneConfig, val_frames: int) -> bool:
    """Whether the run keeps its last validated checkpoint rather than the best-scoring one:
    ``checkpoint_rule`` last, or auto with a validation part too small to choose by."""
    if config.checkpoint_rule == "auto":
        return val_frames < TINY_VALIDATION_FRAMES
    return config.checkpoint_rule == "last"


class _Stop(Exception):
    """Raised inside the trainer's loop to end a run early; ``reason`` goes in the result."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def validation_score(model: Detector, frames: Sequence[LabelledFrame], metric: str) -> float:
    """Mean over classes with ground truth of the moderate 3D AP (KITTI) or L1 AP (Waymo)."""
    from dadt_ros.eval.runner import evaluate_model

    result = evaluate_model(model, list(frames), metric=metric, progress=False)
    values = []
    for per_class in result["classes"].values():
        value = per_class["3d_r40"]["moderate"] if metric == "kitti" else per_class["ap_l1"]
        if value is not None:
            values.append(value)
    return float(np.mean(values)) if values else 0.0


def ema_decay_at(decay: float, step: int) -> float:
    """The EMA's decay after optimiser step ``step`` (1-based): ``decay``, warmed up as
    ``(1 + step) / (10 + step)`` so that early averages do not stay anchored at the start
    weights (the first update keeps 2/11 of the start weights)."""
    return min(decay, (1 + step) / (10 + step))


def update_ema(average: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """``average <- decay * average + (1 - decay) * model`` for every floating-point tensor of
    the state dict (parameters and batch-norm statistics); integer buffers (batch-norm's step
    counter) are copied."""
    with torch.no_grad():
        for avg, cur in zip(
            average.state_dict().values(), model.state_dict().values(), strict=True
        ):
            if avg.dtype.is_floating_point:
                avg.mul_(decay).add_(cur.detach(), alpha=1 - decay)
            else:
                avg.copy_(cur)


class _FinetuneTrainer(Trainer):
    """The Trainer plus an optional weight EMA and periodic validation that keeps the best."""

    def __init__(
        self, *args: Any, ema_decay: float | None, time_budget_s: float, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.ema = copy.deepcopy(self.model).eval() if ema_decay else None
        self.ema_decay = ema_decay
        self.deadline = time.perf_counter() + time_budget_s if time_budget_s > 0 else math.inf

    def save_epoch(self) -> Path:
        """Finetunes are short and restart from scratch: only the best checkpoint is written."""
        return self.out_dir

    def train_step(self, batch: dict) -> dict[str, float]:
        logs = super().train_step(batch)
        if self.ema is not None:
            update_ema(self.ema, self.model, ema_decay_at(self.ema_decay, self.step))
        if time.perf_counter() >= self.deadline:
            raise _Stop("time_budget")
        return logs

    def evaluated_model(self) -> Detector:
        return self.ema if self.ema is not None else self.model


#: One JSON line per validation of a run, written as it happens (the adaptation node's feedback).
VALIDATIONS_FILE = "validations.jsonl"


def finetune(
    init: str | Path | tuple[Detector, CheckpointMeta],
    frames: Sequence[LabelledFrame],
    config: FinetuneConfig,
    out_dir: str | Path,
    *,
    val_frames: Sequence[LabelledFrame] | None = None,
    progress: bool = True,
    log: Callable[[str], None] = _LOG.info,
) -> FinetuneResult:
    """Finetune ``init`` on ``frames``; writes ``best.pt`` (the checkpoint kept, best or last),
    ``result.json`` and the trainer's log under ``out_dir`` and returns where the checkpoint is.
    ``log`` receives the decisions made from the data (camera view, kept checkpoint)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    pretrained, meta = load_checkpoint(init) if not isinstance(init, tuple) else init
    device = choose_device(config.device)  # teacher and student run there
    log(f"device {device.summary()}")
    if pretrained.device != device.torch_device:  # a copy: a caller's model stays where it is
        pretrained = copy.deepcopy(pretrained).to(device.device)
    # The pre-trained backbone, before the student moves (vanilla never asks it).
    teacher = frozen_teacher(pretrained) if config.method == "dadt" else None
    model, fresh_classes = student_model(pretrained, config)
    if fresh_classes and config.head == "keep":
        log(f"head kept; classes new to the checkpoint start fresh: {', '.join(fresh_classes)}")
    if val_frames is None:
        train_frames, val_frames = split_frames(frames, config.val_fraction, config.seed)
    else:
        train_frames = list(frames)
    camera_view = uses_camera_view(config, [*train_frames, *val_frames])
    if camera_view:
        train_frames, val_frames = in_camera_view(train_frames), in_camera_view(val_frames)
        if config.camera_view == "auto":
            log(
                "real KITTI frames (calibration, no simulator metadata): training and validating "
                "inside camera 2's view, where KITTI labels objects (camera_view off: whole cloud)"
            )
    keep_last = keeps_last(config, len(val_frames))
    if keep_last and config.checkpoint_rule == "auto":
        log(
            f"{len(val_frames)} validation frame(s), fewer than {TINY_VALIDATION_FRAMES}: keeping "
            "the last checkpoint, not the best-scoring one"
        )
    elevations = source_elevations(config, meta.sensor) if config.plbg else None
    masked, plbg_seconds = teacher_masks(train_frames, config, elevations)
    z_shift = teacher_z_shift(config, train_frames, meta.sensor)

    source_train = meta.config.get("train", {})
    augment = source_train.get("augment") if config.augment is None else config.augment
    augment = copy_paste_augment(augment, config.copy_paste, model.class_names)
    fov = source_train.get("fov_deg") if config.fov_deg == -1.0 else config.fov_deg
    dataset = DetectionDataset(
        masked,
        point_range=tuple(model.config["point_range"]),
        class_names=model.class_names,
        augment=AugmentConfig.from_dict(augment) if augment else None,
        fov_deg=fov,
        seed=config.seed,
        teacher_z_shift=z_shift,
    )
    steps_per_epoch = math.ceil(len(dataset) / config.batch_size)
    epochs = max(1, math.ceil(config.steps / steps_per_epoch))
    train_config = TrainConfig(
        epochs=epochs,
        batch_size=config.batch_size,
        lr=config.peak_lr(),
        weight_decay=config.weight_decay,
        seed=config.seed,
        fov_deg=fov,
        augment=augment,
        keep_checkpoints=1,
    )
    loss = (
        DadtLoss(teacher, bev_geometry(model), config.weights)
        if config.method == "dadt"
        else DetectionLoss()
    )
    full_config = {**meta.config, "model": model.config, "finetune": asdict(config)}
    trainer = _FinetuneTrainer(
        model,
        dataset,
        train_config,
        out_dir / "trainer",
        full_config=full_config,
        sensor=meta.sensor,
        loss=loss,
        progress=progress,
        ema_decay=config.ema_decay,
        time_budget_s=config.time_budget_s,
        device=device.device,
    )

    # The starting point, scored as the checkpoints will be: a finetune that never beats it
    # leaves the user worse off than not finetuning (dadt finetune then keeps the start).
    start_score = validation_score(model, val_frames, config.metric) if val_frames else None
    validate_every = max(1, epochs // max(config.validations, 1))
    history: list[dict[str, Any]] = []
    best = {"score": -math.inf, "step": 0, "at": 0}  # "at": its index in history
    kept = {"score": -math.inf, "step": 0}
    best_path = out_dir / "best.pt"

    def validate(epoch: int, summary: dict[str, float]) -> None:
        candidate = trainer.evaluated_model()
        score = validation_score(candidate, val_frames, config.metric) if val_frames else 0.0
        history.append({"epoch": epoch, "step": trainer.step, "val_score": score, **summary})
        with (out_dir / VALIDATIONS_FILE).open("a", encoding="utf-8") as file:  # progress
            file.write(json.dumps({"step": trainer.step, "val_score": score}) + "\n")
        improved = score > best["score"]
        if improved:
            best.update(score=score, step=trainer.step, at=len(history) - 1)
        if improved or keep_last:
            kept.update(score=score, step=trainer.step)
            save_checkpoint(
                best_path,
                candidate,
                config=full_config,
                sensor=meta.sensor,
                data_summary={**dataset.summary(), "val_frames": len(val_frames)},
                extra={"finetune_step": trainer.step, "val_score": score, "method": config.method},
            )
        if config.patience and len(history) - 1 - best["at"] >= config.patience:
            raise _Stop("patience")

    def on_epoch_end(epoch: int, summary: dict[str, float]) -> None:
        if epoch % validate_every == 0 or epoch == epochs:
            validate(epoch, summary)

    trainer.on_epoch_end = on_epoch_end  # type: ignore[method-assign]
    started = time.perf_counter()
    stopped = "steps"
    try:
        trainer.fit()
    except _Stop as stop:
        stopped = stop.reason
        if stopped == "time_budget" and (not history or history[-1]["step"] != trainer.step):
            with contextlib.suppress(_Stop):  # the weights trained since the last validation
                validate(trainer.epoch, {})
    seconds = time.perf_counter() - started
    result = FinetuneResult(
        checkpoint=best_path,
        best_step=int(kept["step"]),
        val_score=float(kept["score"]),
        history=history,
        seconds=seconds,
        steps_per_s=trainer.step / seconds,
        frames_per_s=trainer.step * config.batch_size / seconds,
        plbg_seconds=plbg_seconds,
        teacher_z_shift=z_shift,
        kept="last" if keep_last else "best",
        stopped=stopped,
        camera_view=camera_view,
        fresh_classes=fresh_classes,
        start_val_score=start_score,
        start_is_init=config.head == "keep" and not config.classes and not fresh_classes,
    )
    (out_dir / "result.json").write_text(json.dumps(result.to_json(), indent=2))
    return result
