"""Checkpoint files: weights plus everything needed to rebuild and trust them.

A checkpoint is a ``torch.save`` dict read back with ``torch.load(weights_only=True)``, which
unpickles only tensors and plain containers, so a file carrying a pickled callable is refused
without running it. The sha256 covers the weights' names, dtypes, shapes and bytes in key order.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dadt_ros.models.detector import Detector, unwrap
from dadt_ros.models.registry import ModelConfigError

FORMAT = "dadt_ros.checkpoint/1"
_PLAIN = (str, int, float, bool, type(None))


class CheckpointError(ValueError):
    """A checkpoint that cannot be read, fails verification, or does not fit its architecture.
    ``reason`` is a short key saying which check failed (``unreadable``, ``weights_sha256``,
    ``non_finite_weights``, or ``malformed`` for the rest), so refusals can be counted."""

    def __init__(self, message: str, reason: str = "malformed") -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class CheckpointMeta:
    """What a checkpoint says about its weights. ``config`` is the full config (``model`` and
    ``train`` sections); ``data_summary`` describes the training data (frames, classes, ...)."""

    config: dict[str, Any]
    class_names: tuple[str, ...]
    sensor: str
    data_summary: dict[str, Any]
    weights_sha256: str
    extra: dict[str, Any] = field(default_factory=dict)


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """SHA-256 of a state dict's tensors, by key order, independent of device."""
    digest = hashlib.sha256()
    for key in sorted(state_dict):
        tensor = state_dict[key].detach().cpu().contiguous()
        digest.update(f"{key}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _check_plain(value: Any, where: str, allow_tensors: bool) -> None:
    """Only values ``weights_only`` loading can bring back: plain types, containers, tensors."""
    if isinstance(value, _PLAIN) or (allow_tensors and isinstance(value, torch.Tensor)):
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str | int):
                raise CheckpointError(f"{where}: key {key!r} is not a string")
            _check_plain(item, f"{where}.{key}", allow_tensors)
        return
    if isinstance(value, list | tuple):
        for index, item in enumerate(value):
            _check_plain(item, f"{where}[{index}]", allow_tensors)
        return
    raise CheckpointError(
        f"{where}: {type(value).__name__} cannot be stored (use str/int/float/bool/None, lists, dicts)"
    )


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    *,
    config: dict[str, Any],
    sensor: str,
    data_summary: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> str:
    """Write ``model`` (a :class:`Detector`, possibly DDP-wrapped) to ``path``; returns the sha256.

    ``config`` must hold the ``model`` section the detector was built from.
    """
    detector = unwrap(model)
    if "model" not in config:
        raise CheckpointError("config must hold the 'model' section the detector was built from")
    _check_plain(config, "config", allow_tensors=False)
    _check_plain(data_summary, "data_summary", allow_tensors=False)
    _check_plain(extra or {}, "extra", allow_tensors=True)
    state = {k: v.detach().cpu().contiguous() for k, v in detector.state_dict().items()}
    sha = weights_sha256(state)
    payload = {
        "format": FORMAT,
        "state_dict": state,
        "weights_sha256": sha,
        "config": config,
        "class_names": list(detector.class_names),
        "sensor": str(sensor),
        "data_summary": data_summary,
        "extra": extra or {},
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # atomic: a reader never sees half a file
    return sha


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The verified payload dict of a checkpoint file, without building a model."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, AttributeError) as exc:
        raise CheckpointError(
            f"{path}: not a readable weights-only checkpoint (refused to unpickle): {exc}",
            reason="unreadable",
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} file")
    for key in ("state_dict", "weights_sha256", "config", "class_names", "sensor", "data_summary"):
        if key not in payload:
            raise CheckpointError(f"{path}: lacks {key!r}")
    state = payload["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: state_dict is not a dict of tensors")
    sha = weights_sha256(state)
    if sha != payload["weights_sha256"]:
        raise CheckpointError(
            f"{path}: weights sha256 {sha[:12]}... does not match the recorded "
            f"{str(payload['weights_sha256'])[:12]}... (file altered or corrupt)",
            reason="weights_sha256",
        )
    bad = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise CheckpointError(
            f"{path}: non-finite weights in {', '.join(bad[:5])}", reason="non_finite_weights"
        )
    return payload


def check_architecture(model: nn.Module, state_dict: dict[str, torch.Tensor], source: str) -> None:
    """Raise :class:`CheckpointError` unless the keys and shapes match ``model``'s exactly."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    mismatched = [
        f"{k} {tuple(state_dict[k].shape)} vs {tuple(expected[k].shape)}"
        for k in sorted(set(expected) & set(state_dict))
        if state_dict[k].shape != expected[k].shape
    ]
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} ({', '.join(missing[:3])})")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)} ({', '.join(unexpected[:3])})")
    if mismatched:
        problems.append(f"shape mismatch {len(mismatched)} ({'; '.join(mismatched[:3])})")
    if problems:
        raise CheckpointError(
            f"{source}: weights do not fit the architecture: {', '.join(problems)}"
        )


def load_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[Detector, CheckpointMeta]:
    """Rebuild the detector from the file's config and load its verified weights."""
    payload = read_checkpoint(path, map_location)
    config = payload["config"]
    try:
        model = Detector(config["model"])
    except (ModelConfigError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: its config does not build a detector: {exc}") from exc
    if list(model.class_names) != list(payload["class_names"]):
        raise CheckpointError(
            f"{path}: class names {payload['class_names']} differ from its config's {model.class_names}"
        )
    check_architecture(model, payload["state_dict"], str(path))
    model.load_state_dict(payload["state_dict"])
    model.to(map_location)
    meta = CheckpointMeta(
        config=config,
        class_names=tuple(payload["class_names"]),
        sensor=payload["sensor"],
        data_summary=payload["data_summary"],
        weights_sha256=payload["weights_sha256"],
        extra=payload.get("extra", {}),
    )
    return model.eval(), meta
