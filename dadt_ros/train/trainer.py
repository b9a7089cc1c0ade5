"""Training loop: AdamW, one-cycle LR, gradient clipping, CSV log, per-epoch checkpoints, resume,
optional DDP. The loss is a strategy object (``compute_loss(model, batch) -> (loss, logs)``), kept
apart from the loop so DADT can add teacher losses without touching it.
"""

from __future__ import annotations

import csv
import math
import random
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from dadt_ros.compute.device import current_device
from dadt_ros.compute.threads import tick_threads
from dadt_ros.models.checkpoint import save_checkpoint
from dadt_ros.models.detector import Detector, unwrap
from dadt_ros.train.dataset import DetectionDataset, batch_to, collate
from dadt_ros.train.distributed import DistInfo, all_reduce_mean

STATE_FILE = "train_state.pt"
LOG_FILE = "log.csv"


class LossStrategy(Protocol):
    def __call__(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        """Loss to minimise and float logs. ``model`` may be DDP-wrapped: run the forward as
        ``model(batch)`` so gradients synchronise, and reach the detector with ``unwrap``."""
        ...


class DetectionLoss:
    """Plain supervised detection loss (the vanilla fine-tuning objective).

    Subclasses adding terms on the BEV map can override :meth:`from_outputs` and reuse
    ``out["bev"]`` (the student's ``F``) instead of running the backbone twice.
    """

    def __call__(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        return self.from_outputs(model, batch, model(batch))

    def from_outputs(
        self, model: nn.Module, batch: dict, out: dict[str, Any]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        detector = unwrap(model)
        loss, logs = detector.loss(out["head"], detector.build_targets(batch))
        return loss, {"loss": float(loss.detach()), **logs}


@dataclass
class TrainConfig:
    """The ``train`` section of a config. ``augment`` holds :class:`AugmentConfig` options
    (``None``: no augmentation); ``fov_deg`` crops points to a forward wedge before it;
    boxes with fewer than ``min_points`` points become ignore regions."""

    epochs: int = 40
    batch_size: int = 4
    lr: float = 3e-3
    weight_decay: float = 0.01
    grad_clip: float = 10.0
    pct_start: float = 0.4
    div_factor: float = 10.0
    final_div_factor: float = 100.0
    seed: int = 0
    num_workers: int = 0
    log_every: int = 1
    keep_checkpoints: int = 3
    fov_deg: float | None = None
    min_points: int = 1
    augment: dict[str, Any] | None = field(default_factory=dict)

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None, **overrides: Any) -> TrainConfig:
        values = {**(values or {}), **{k: v for k, v in overrides.items() if v is not None}}
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown train options {sorted(unknown)}")
        config = cls(**values)
        if config.epochs < 1 or config.batch_size < 1 or config.lr <= 0:
            raise ValueError(f"epochs, batch_size and lr must be positive, got {config}")
        return config


def seed_everything(seed: int) -> None:
    random.seed(seed)
    torch.manual_seed(seed)


class _CsvLog:
    """Appends rows; the header is fixed by the first row written to a new file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fields: list[str] | None = None
        if path.exists() and path.stat().st_size:
            with path.open() as f:
                self.fields = next(csv.reader(f))

    def write(self, row: dict[str, Any]) -> None:
        new = self.fields is None
        if new:
            fixed = ["kind", "epoch", "step", "lr", "seconds"]
            self.fields = fixed + sorted(k for k in row if k not in fixed)
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)


class Trainer:
    """Trains ``model`` on ``dataset``; writes ``log.csv``, ``checkpoints/epoch_NNN.pt``,
    ``model_last.pt`` and ``train_state.pt`` (for :meth:`resume`) under ``out_dir``.

    Extension points: pass ``loss`` (a :class:`LossStrategy`) or override :meth:`compute_loss`;
    override :meth:`trainable_parameters` / :meth:`build_optimizer` for other parameter groups;
    :meth:`on_epoch_end` runs after each epoch's checkpoint.

    The device is ``device`` when given, else ``dist_info``'s (a torchrun rank's), else the
    process's (:func:`~dadt_ros.compute.device.current_device`, set by ``--device``).
    """

    def __init__(
        self,
        model: Detector,
        dataset: DetectionDataset,
        config: TrainConfig,
        out_dir: str | Path,
        *,
        full_config: dict[str, Any],
        sensor: str = "unknown",
        loss: LossStrategy | None = None,
        dist_info: DistInfo | None = None,
        data_summary: dict[str, Any] | None = None,
        progress: bool = True,
        device: torch.device | str | None = None,
    ) -> None:
        if len(dataset) == 0:
            raise ValueError("the training set is empty")
        self.config = config
        self.dist = dist_info or DistInfo()
        if device is None:
            device = self.dist.device if dist_info is not None else current_device().device
        self.device = torch.device(device)
        self.out_dir = Path(out_dir)
        self.full_config = full_config
        self.sensor = sensor
        self.loss_fn: LossStrategy = loss or DetectionLoss()
        self.progress = progress
        self.model = model.to(self.device)
        self.net: nn.Module = self.model
        if self.dist.enabled:
            device_ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = nn.parallel.DistributedDataParallel(self.model, device_ids=device_ids)
        self.dataset = dataset
        self.sampler = DistributedSampler(
            dataset,
            num_replicas=self.dist.world_size,
            rank=self.dist.rank,
            shuffle=True,
            seed=config.seed,
        )
        self.loader = DataLoader(
            dataset,
            batch_size=config.batch_size,
            sampler=self.sampler,
            collate_fn=collate,
            num_workers=config.num_workers,
            pin_memory=self.device.type == "cuda",
        )
        self.steps_per_epoch = len(self.loader)
        self.optimizer = self.build_optimizer()
        self.scheduler = self.build_scheduler(self.optimizer, config.epochs * self.steps_per_epoch)
        self.epoch = 0  # epochs completed
        self.step = 0
        self.data_summary = data_summary if data_summary is not None else dataset.summary()
        self.history: list[dict[str, float]] = []

    # ---------------------------------------------------------------- extension points

    def compute_loss(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        return self.loss_fn(model, batch)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.model.parameters() if p.requires_grad]

    def build_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.AdamW(
            self.trainable_parameters(), lr=self.config.lr, weight_decay=self.config.weight_decay
        )

    def build_scheduler(self, optimizer: torch.optim.Optimizer, total_steps: int):
        return torch.optim.lr_scheduler.OneCycleLR(
            optimizer,
            max_lr=self.config.lr,
            total_steps=max(total_steps, 1),
            pct_start=self.config.pct_start,
            div_factor=self.config.div_factor,
            final_div_factor=self.config.final_div_factor,
        )

    def on_epoch_end(self, epoch: int, summary: dict[str, float]) -> None:
        """Called on every rank after epoch ``epoch`` (1-based) is logged and saved."""

    # ---------------------------------------------------------------- loop

    def train_step(self, batch: dict) -> dict[str, float]:
        if self.device.type == "cpu":
            tick_threads()  # follow the load between steps
        self.net.train()
        batch = batch_to(batch, self.device)
        loss, logs = self.compute_loss(self.net, batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss at step {self.step}: {logs}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = nn.utils.clip_grad_norm_(self.trainable_parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        return {**logs, "grad_norm": float(norm)}

    def fit(
        self, on_step: Callable[[dict[str, float]], None] | None = None
    ) -> list[dict[str, float]]:
        """Run the remaining epochs; returns one summary (mean logs) per epoch run."""
        from tqdm import tqdm

        log = _CsvLog(self.out_dir / LOG_FILE) if self.dist.is_main else None
        if self.dist.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        for epoch in range(self.epoch + 1, self.config.epochs + 1):
            self.sampler.set_epoch(epoch)
            self.dataset.set_epoch(epoch)
            totals: dict[str, float] = {}
            bar = tqdm(
                self.loader,
                desc=f"epoch {epoch}/{self.config.epochs}",
                disable=not (self.progress and self.dist.is_main),
                leave=False,
            )
            for batch in bar:
                started = time.perf_counter()
                lr = self.optimizer.param_groups[0]["lr"]
                logs = self.train_step(batch)
                for key, value in logs.items():
                    totals[key] = totals.get(key, 0.0) + value
                bar.set_postfix(loss=f"{logs.get('loss', math.nan):.3f}")
                if on_step is not None:
                    on_step(logs)
                if log is not None and self.step % self.config.log_every == 0:
                    row = {"kind": "step", "epoch": epoch, "step": self.step, "lr": lr}
                    log.write({**row, "seconds": time.perf_counter() - started, **logs})
            summary = all_reduce_mean(
                {k: v / self.steps_per_epoch for k, v in totals.items()}, self.dist
            )
            self.epoch = epoch
            self.history.append(summary)
            if self.progress and self.dist.is_main:
                parts = ", ".join(f"{k} {v:.4g}" for k, v in summary.items())
                tqdm.write(f"epoch {epoch}/{self.config.epochs}: {parts}")
            if log is not None:
                row = {
                    "kind": "epoch",
                    "epoch": epoch,
                    "step": self.step,
                    "lr": self.optimizer.param_groups[0]["lr"],
                }
                log.write({**row, "seconds": "", **summary})
                self.save_epoch()
            if self.dist.enabled:
                torch.distributed.barrier()
            self.on_epoch_end(epoch, summary)
        return self.history

    # ---------------------------------------------------------------- checkpoints and resume

    def save_epoch(self) -> Path:
        """Model checkpoint of the current epoch plus the resume state (main rank only)."""
        folder = self.out_dir / "checkpoints"
        path = folder / f"epoch_{self.epoch:03d}.pt"
        extra = {"epoch": self.epoch, "step": self.step, "history": self.history}
        save_checkpoint(
            path,
            self.model,
            config=self.full_config,
            sensor=self.sensor,
            data_summary=self.data_summary,
            extra=extra,
        )
        shutil.copyfile(path, self.out_dir / "model_last.pt")
        if self.config.keep_checkpoints > 0:
            for stale in sorted(folder.glob("epoch_*.pt"))[: -self.config.keep_checkpoints]:
                stale.unlink()
        self.save_state(self.out_dir / STATE_FILE)
        return path

    def state_dict(self) -> dict[str, Any]:
        state = {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "epoch": self.epoch,
            "step": self.step,
            "epochs": self.config.epochs,
            "steps_per_epoch": self.steps_per_epoch,
            "history": self.history,
            "train_config": asdict(self.config),
            "torch_rng": torch.get_rng_state(),
        }
        if torch.cuda.is_available():
            state["cuda_rng"] = torch.cuda.get_rng_state_all()
        return state

    def save_state(self, path: Path) -> None:
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.state_dict(), tmp)
        tmp.replace(path)

    def resume(self, path: str | Path | None = None) -> bool:
        """Load ``train_state.pt`` (default: the one in ``out_dir``) if present; True if loaded."""
        path = Path(path) if path is not None else self.out_dir / STATE_FILE
        if not path.exists():
            return False
        state = torch.load(path, map_location="cpu", weights_only=True)
        if (
            state["epochs"] != self.config.epochs
            or state["steps_per_epoch"] != self.steps_per_epoch
        ):
            raise ValueError(
                f"{path}: saved for {state['epochs']} epochs of {state['steps_per_epoch']} steps, "
                f"now {self.config.epochs} of {self.steps_per_epoch}; the LR schedule would not match"
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.epoch, self.step = int(state["epoch"]), int(state["step"])
        self.history = list(state["history"])
        torch.set_rng_state(state["torch_rng"])
        if "cuda_rng" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        return True
