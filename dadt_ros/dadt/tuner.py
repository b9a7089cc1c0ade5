"""Few-shot finetuning of a pre-trained detector on labelled target frames: vanilla or DADT.

Both methods start the student from the pre-trained backbone with a new, randomly initialised
head (paper section III-A). DADT adds a frozen teacher backbone fed the target cloud resampled to
the source sensor's beam count (PLBG), optionally also moved to the source sensor's mounting
height (``teacher_height``), and the BEV similarity losses (:mod:`dadt_ros.dadt.objective`).
The checkpoint kept is the one that scores best on a held-out validation part of the frames.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dadt_ros.beams import pseudo_low_beam
from dadt_ros.dadt.objective import DadtLoss, DadtWeights, bev_geometry, frozen_teacher
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.models.checkpoint import CheckpointMeta, load_checkpoint, save_checkpoint
from dadt_ros.models.detector import Detector
from dadt_ros.train import DetectionDataset, DetectionLoss, TrainConfig, Trainer
from dadt_ros.train.dataset import AugmentConfig

METHODS = ("vanilla", "dadt")
#: PLBG beam selections: ``match`` keeps the target beams nearest the source sensor's elevation
#: table (see :mod:`dadt_ros.beams.plbg`), ``even`` keeps ``source_beams`` evenly spaced beams
#: (the paper's rule), ``auto`` (default) is ``match`` when the source sensor is a known profile
#: and ``even`` otherwise (a checkpoint of some other sensor still finetunes).
PLBG_SELECTIONS = ("auto", "match", "even")
#: Teacher height: ``align`` shifts the teacher's cloud so the road lies as far below it as
#: below the source sensor (the target's height estimated from the frames unless given, the
#: source's from its sensor profile); ``off`` (the paper) leaves it where the target sensor is;
#: ``auto`` (default) is ``align`` where the source sensor has a profile and the frames show a
#: road, else ``off``. docs/results/session3.md measures it.
TEACHER_HEIGHTS = ("auto", "align", "off")


@dataclass
class FinetuneConfig:
    """How to finetune. ``steps`` is a fixed optimiser-step budget so runs of different frame
    counts cost the same; ``val_fraction`` of the frames (at least one) is held out to choose the
    checkpoint. ``ema_decay`` keeps an exponential moving average of the weights and validates
    that instead (the paper's continual setting)."""

    method: str = "dadt"
    plbg: bool = True
    use_lo: bool = True
    use_lc: bool = True
    lambda_c: float = 1.0
    lambda_o: float = 1.0
    source_beams: int = 40
    plbg_select: str = "auto"
    source_sensor: str | None = None  # None: the checkpoint's sensor (its elevation table)
    teacher_height: str = "auto"
    target_mount_height: float | None = None  # None with "align": estimated from the frames
    steps: int = 400
    batch_size: int = 4
    lr: float = 2e-3
    weight_decay: float = 0.01
    val_fraction: float = 0.2
    validations: int = 4
    ema_decay: float | None = None
    metric: str = "kitti"
    seed: int = 0
    new_head: bool = True
    augment: dict[str, Any] | None = None  # None: the pre-training config's augmentation
    fov_deg: float | None = field(default=-1.0)  # -1: the pre-training config's value

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.steps < 1 or self.batch_size < 1 or not 0 <= self.val_fraction < 1:
            raise ValueError("steps and batch_size must be >= 1 and val_fraction in [0, 1)")
        if self.source_beams < 1:
            raise ValueError("source_beams must be >= 1")
        if self.plbg_select not in PLBG_SELECTIONS:
            raise ValueError(f"plbg_select must be one of {PLBG_SELECTIONS}")
        if self.teacher_height not in TEACHER_HEIGHTS:
            raise ValueError(f"teacher_height must be one of {TEACHER_HEIGHTS}")
        if self.target_mount_height is not None and not 0 < self.target_mount_height < 10:
            raise ValueError("target_mount_height must be in (0, 10) m")

    @property
    def weights(self) -> DadtWeights:
        dadt = self.method == "dadt"
        return DadtWeights(
            lambda_c=self.lambda_c,
            lambda_o=self.lambda_o,
            use_lc=dadt and self.use_lc,
            use_lo=dadt and self.use_lo,
        )


@dataclass
class FinetuneResult:
    checkpoint: Path
    best_step: int
    val_score: float
    history: list[dict[str, Any]]
    seconds: float
    steps_per_s: float
    frames_per_s: float
    plbg_seconds: float
    teacher_z_shift: float = 0.0

    def to_json(self) -> dict[str, Any]:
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
    from dadt_ros.sim.profiles import PROFILES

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
    from dadt_ros.sim.profiles import PROFILES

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


def validation_score(model: Detector, frames: Sequence[LabelledFrame], metric: str) -> float:
    """Mean over classes with ground truth of the moderate 3D AP (KITTI) or L1 AP (Waymo)."""
    from dadt_ros.evaluate_model import evaluate_model

    result = evaluate_model(model, list(frames), metric=metric, progress=False)
    values = []
    for per_class in result["classes"].values():
        value = per_class["3d_r40"]["moderate"] if metric == "kitti" else per_class["ap_l1"]
        if value is not None:
            values.append(value)
    return float(np.mean(values)) if values else 0.0


class _FinetuneTrainer(Trainer):
    """The Trainer plus an optional weight EMA and periodic validation that keeps the best."""

    def __init__(self, *args: Any, ema_decay: float | None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.ema = copy.deepcopy(self.model).eval() if ema_decay else None
        self.ema_decay = ema_decay

    def save_epoch(self) -> Path:
        """Finetunes are short and restart from scratch: only the best checkpoint is written."""
        return self.out_dir

    def train_step(self, batch: dict) -> dict[str, float]:
        logs = super().train_step(batch)
        if self.ema is not None:
            # Warm-up: early averages must not stay anchored to the freshly reset head.
            decay = min(self.ema_decay, (1 + self.step) / (10 + self.step))
            with torch.no_grad():
                for avg, cur in zip(
                    self.ema.state_dict().values(), self.model.state_dict().values(), strict=True
                ):
                    if avg.dtype.is_floating_point:
                        avg.mul_(decay).add_(cur.detach(), alpha=1 - decay)
                    else:
                        avg.copy_(cur)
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
) -> FinetuneResult:
    """Finetune ``init`` on ``frames``; writes ``best.pt``, ``result.json`` and the trainer's log
    under ``out_dir`` and returns where the best checkpoint is."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    model, meta = load_checkpoint(init) if not isinstance(init, tuple) else init
    model = copy.deepcopy(model)
    teacher = frozen_teacher(model)  # the pre-trained backbone, before the student moves
    if config.new_head:
        model.reset_head(config.seed)
    if val_frames is None:
        train_frames, val_frames = split_frames(frames, config.val_fraction, config.seed)
    else:
        train_frames = list(frames)
    elevations = source_elevations(config, meta.sensor) if config.plbg else None
    masked, plbg_seconds = teacher_masks(train_frames, config, elevations)
    z_shift = teacher_z_shift(config, train_frames, meta.sensor)

    source_train = meta.config.get("train", {})
    augment = source_train.get("augment") if config.augment is None else config.augment
    augment = dict(augment or {})
    augment.pop("gt_sampling", None)  # ~100 frames give too few objects to sample from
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
        lr=config.lr,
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
    full_config = {**meta.config, "finetune": asdict(config)}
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
    )

    validate_every = max(1, epochs // max(config.validations, 1))
    history: list[dict[str, Any]] = []
    best = {"score": -math.inf, "step": 0}
    best_path = out_dir / "best.pt"

    def on_epoch_end(epoch: int, summary: dict[str, float]) -> None:
        if epoch % validate_every and epoch != epochs:
            return
        candidate = trainer.evaluated_model()
        score = validation_score(candidate, val_frames, config.metric) if val_frames else 0.0
        history.append({"epoch": epoch, "step": trainer.step, "val_score": score, **summary})
        with (out_dir / VALIDATIONS_FILE).open("a", encoding="utf-8") as file:  # progress
            file.write(json.dumps({"step": trainer.step, "val_score": score}) + "\n")
        if score > best["score"]:
            best.update(score=score, step=trainer.step)
            save_checkpoint(
                best_path,
                candidate,
                config=full_config,
                sensor=meta.sensor,
                data_summary={**dataset.summary(), "val_frames": len(val_frames)},
                extra={"finetune_step": trainer.step, "val_score": score, "method": config.method},
            )

    trainer.on_epoch_end = on_epoch_end  # type: ignore[method-assign]
    started = time.perf_counter()
    trainer.fit()
    seconds = time.perf_counter() - started
    result = FinetuneResult(
        checkpoint=best_path,
        best_step=int(best["step"]),
        val_score=float(best["score"]),
        history=history,
        seconds=seconds,
        steps_per_s=trainer.step / seconds,
        frames_per_s=trainer.step * config.batch_size / seconds,
        plbg_seconds=plbg_seconds,
        teacher_z_shift=z_shift,
    )
    (out_dir / "result.json").write_text(json.dumps(result.to_json(), indent=2))
    return result
