"""The detector an online node runs, and the checks a new one must pass before it replaces it.

:class:`ModelHolder` keeps the current and the previous model as one immutable tuple, so the
inference thread reads it without a lock and always sees a matching (model, version) pair; a swap
lands between two frames. :meth:`ModelHolder.load_update` turns untrusted checkpoint bytes (a
``dadt_interfaces/ModelUpdate``) into a ready model or a :class:`UpdateRefused` naming the reason,
and is meant to run on a thread of its own: it builds a whole detector. :class:`InferenceWorker`
is the thread that serves frames with whatever model is current.

Also here: the per-sensor intensity scaling applied to points before the model sees them.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dadt_ros.models.checkpoint import (
    CheckpointError,
    CheckpointMeta,
    check_architecture,
    load_checkpoint,
    read_checkpoint,
)
from dadt_ros.models.detector import Detector
from dadt_ros.models.registry import ModelConfigError
from dadt_ros.models.serving import prepare_for_inference
from dadt_ros.runtime.intensity import INTENSITY_MODES, normalise_intensity  # noqa: F401

#: Checkpoints are ~10 MB; anything this large is not one of ours and is refused unread.
MAX_UPDATE_BYTES = 512 * 1024 * 1024
#: Model config entries that define what the weights mean. Decoding options of the head
#: (thresholds, NMS) and the runtime section may differ between versions.
ARCHITECTURE_KEYS: tuple[str, ...] = (
    "class_names",
    "point_range",
    "voxel_size",
    "encoder_3d",
    "bev_encoder",
)


class UpdateRefused(CheckpointError):
    """A model update that failed validation; ``reason`` is a short key for counting."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(" ".join(message.split()), reason)  # one log line, even for torch's essays


@dataclass(frozen=True)
class LoadedModel:
    """A model as served: the model, its version and its checkpoint's metadata."""

    model: Any
    version: str
    meta: CheckpointMeta | None


@dataclass
class SwapRecord:
    """One model change. ``gap_s`` is filled in once a frame has run on the new model: the time
    between the last frame published by the old model and the first published by the new one."""

    version: str
    previous_version: str
    kind: str  # "update", "reload" or "rollback"
    at_monotonic: float
    validated_s: float = 0.0
    gap_s: float | None = None


def checkpoint_version(meta: CheckpointMeta, source: str | Path) -> str:
    """The version of a checkpoint read from a file: its ``extra["version"]`` when it names one,
    else the file name and the start of its weights sha256."""
    named = meta.extra.get("version") if isinstance(meta.extra, dict) else None
    if isinstance(named, str) and named:
        return named
    return f"{Path(source).name}#{meta.weights_sha256[:12]}"


def _architecture(config: dict[str, Any]) -> dict[str, Any]:
    section = {key: config.get(key) for key in ARCHITECTURE_KEYS}
    section["head"] = (config.get("head") or {}).get("name")
    return section


def _park(model: Any) -> None:
    """A model kept only for rollback lets go of its serving engine: an ONNX Runtime session
    holds tens of MB of arena (measured in the soak: +100 MB per kept session). A frame still
    running on it keeps the engine it started with."""
    if isinstance(model, Detector):
        model.set_dense_engine(None)


def _unpark(model: Any) -> None:
    """Prepare a model served again as its plan says (it serves in PyTorch until then)."""
    if isinstance(model, Detector) and model.dense_engine is None and model.serving_plan:
        prepare_for_inference(model)


class ModelHolder:
    """Current and previous model, swap history, and update counters (thread-safe)."""

    def __init__(
        self, model: Any, version: str, meta: CheckpointMeta | None = None, history: int = 20
    ) -> None:
        self._state: tuple[LoadedModel, LoadedModel | None] = (
            LoadedModel(model, version, meta),
            None,
        )
        self._lock = threading.Lock()
        self.swaps: deque[SwapRecord] = deque(maxlen=history)
        self.refused: Counter[str] = Counter()
        self.accepted = 0
        self._last_frame: tuple[str, float] | None = None

    @classmethod
    def from_checkpoint(cls, path: str | Path, history: int = 20) -> ModelHolder:
        """A holder serving the checkpoint at ``path`` (:class:`CheckpointError` if it is bad)."""
        model, meta = load_checkpoint(path)
        prepare_for_inference(model)
        return cls(model, checkpoint_version(meta, path), meta, history)

    # ------------------------------------------------------------------------ serving

    def current(self) -> tuple[Any, str]:
        """``(model, version)``; lock-free: the state tuple is replaced, never changed."""
        current = self._state[0]
        return current.model, current.version

    @property
    def current_meta(self) -> CheckpointMeta | None:
        """The metadata of the model being served (None when it came from no checkpoint)."""
        return self._state[0].meta

    @property
    def previous_version(self) -> str | None:
        """The version the last swap replaced (None before any swap)."""
        previous = self._state[1]
        return None if previous is None else previous.version

    def swap(
        self,
        model: Any,
        version: str,
        meta: CheckpointMeta | None,
        *,
        kind: str = "update",
        validated_s: float = 0.0,
    ) -> SwapRecord:
        """Serve ``model`` from the next frame on; the model it replaces becomes the previous."""
        with self._lock:
            old = self._state[0]
            self._state = (LoadedModel(model, version, meta), old)
            record = self._record(version, old.version, kind, validated_s)
        _park(old.model)
        return record

    def rollback(self) -> SwapRecord:
        """Serve the previous model again (the current one becomes the previous, so a second
        rollback undoes the first). :class:`CheckpointError` when there is none."""
        with self._lock:
            current, previous = self._state
            if previous is None:
                raise CheckpointError(
                    f"no previous model to roll back to (serving {current.version})"
                )
            self._state = (previous, current)
            record = self._record(previous.version, current.version, "rollback", 0.0)
        _park(current.model)
        _unpark(previous.model)
        return record

    def _record(self, version: str, previous: str, kind: str, validated_s: float) -> SwapRecord:
        record = SwapRecord(version, previous, kind, time.monotonic(), validated_s)
        self.swaps.append(record)
        return record

    def record_frame(self, version: str, published_at: float) -> SwapRecord | None:
        """Note that a frame run on ``version`` was published at ``published_at`` (monotonic s).
        On the first frame of a new version, sets and returns the gap of its swap record."""
        with self._lock:
            last, self._last_frame = self._last_frame, (version, published_at)
            if last is None or last[0] == version:
                return None
            for record in reversed(self.swaps):
                if record.version == version and record.gap_s is None:
                    record.gap_s = published_at - last[1]
                    return record
            return None

    # ------------------------------------------------------------------------ validation

    def load_update(
        self, data: bytes, expected_sha256: str | None = None
    ) -> tuple[Any, CheckpointMeta]:
        """Validate checkpoint bytes and build the model they hold, ready to :meth:`swap` in.

        In order: size, sha256 of the bytes (when ``expected_sha256`` is given), weights-only
        unpickling and the checkpoint's own weights sha256 and finiteness (via
        :func:`read_checkpoint`), class names, architecture (config and state-dict keys/shapes)
        against the running model. Raises :class:`UpdateRefused`, counted in :attr:`refused`.
        """
        try:
            model, meta = self._validate(bytes(data), expected_sha256)
        except UpdateRefused as exc:
            with self._lock:
                self.refused[exc.reason] += 1
            raise
        with self._lock:
            self.accepted += 1
        return model, meta

    def refuse(self, reason: str, message: str) -> UpdateRefused:
        """Count a refusal found outside :meth:`load_update` (say, a URI that cannot be read)
        and return the exception to raise."""
        with self._lock:
            self.refused[reason] += 1
        return UpdateRefused(reason, message)

    def _validate(self, data: bytes, expected_sha256: str | None) -> tuple[Any, CheckpointMeta]:
        if not data:
            raise UpdateRefused("empty", "model update carries no checkpoint bytes")
        if len(data) > MAX_UPDATE_BYTES:
            raise UpdateRefused(
                "too_large", f"model update of {len(data)} bytes exceeds {MAX_UPDATE_BYTES}"
            )
        if expected_sha256:
            actual = hashlib.sha256(data).hexdigest()
            if actual != expected_sha256.strip().lower():
                raise UpdateRefused(
                    "file_sha256",
                    f"checkpoint bytes have sha256 {actual[:12]}..., the update says "
                    f"{expected_sha256[:12]}... (corrupt or tampered in transit)",
                )
        payload = self._read(data)
        running, _ = self.current()
        if not isinstance(payload["class_names"], list | tuple):
            raise UpdateRefused("malformed", "update's class_names is not a list")
        names = [str(n) for n in payload["class_names"]]
        if names != list(running.class_names):
            raise UpdateRefused(
                "class_names",
                f"update detects {names}, the running model {list(running.class_names)}",
            )
        config = payload["config"].get("model") if isinstance(payload["config"], dict) else None
        if not isinstance(config, dict):
            raise UpdateRefused("config", "update's config has no 'model' section")
        theirs, ours = _architecture(config), _architecture(running.config)
        differing = sorted(key for key in ours if theirs[key] != ours[key])
        if differing:
            raise UpdateRefused(
                "architecture",
                f"update's model config differs from the running model in {', '.join(differing)}",
            )
        try:
            check_architecture(running, payload["state_dict"], "model update")
        except CheckpointError as exc:
            raise UpdateRefused("architecture", str(exc)) from exc
        try:
            model = Detector(config)
        except (ModelConfigError, KeyError, TypeError, ValueError) as exc:
            raise UpdateRefused(
                "config", f"update's config does not build a detector: {exc}"
            ) from exc
        try:
            model.load_state_dict(payload["state_dict"])
        except RuntimeError as exc:  # e.g. a tensor whose dtype cannot be copied in
            raise UpdateRefused("architecture", f"weights do not load: {exc}") from exc
        meta = CheckpointMeta(
            config=payload["config"],
            class_names=tuple(names),
            sensor=str(payload["sensor"]),
            data_summary=payload["data_summary"],
            weights_sha256=str(payload["weights_sha256"]),
            extra=payload.get("extra") or {},
        )
        prepare_for_inference(model.eval())  # off the serving thread: export, measure once
        return model, meta

    @staticmethod
    def _read(data: bytes) -> dict[str, Any]:
        """read_checkpoint of the bytes (it takes a path, hence the private temporary file)."""
        handle, name = tempfile.mkstemp(prefix="dadt_update_", suffix=".pt")
        try:
            with os.fdopen(handle, "wb") as file:
                file.write(data)
            return read_checkpoint(name)
        except CheckpointError as exc:
            raise UpdateRefused(exc.reason, str(exc).replace(name, "model update")) from exc
        except Exception as exc:  # untrusted bytes: any failure to parse is a refusal
            raise UpdateRefused(
                "unreadable", f"model update is not a readable checkpoint: {exc}"
            ) from exc
        finally:
            os.unlink(name)

    def counts(self) -> dict[str, Any]:
        """Snapshot for diagnostics: accepted, refused per reason, swaps."""
        with self._lock:
            return {
                "accepted": self.accepted,
                "refused": dict(self.refused),
                "swaps": len(self.swaps),
                "last_swap": None if not self.swaps else self.swaps[-1],
            }


class InferenceWorker:
    """The inference thread: takes the newest frame from ``slot``, runs the model that is
    current when the frame starts (``infer(model, frame)``) and hands the result to
    ``publish(frame, result, version)``. The model is read once per frame, so a swap never
    interrupts or drops one. An exception from ``infer``/``publish`` is counted in
    :attr:`errors` and passed to ``on_error``; the thread goes on with the next frame. The first
    frame published by a newly swapped-in model passes its :class:`SwapRecord` (gap measured)
    to ``on_new_model``."""

    def __init__(
        self,
        holder: ModelHolder,
        slot: Any,
        infer: Callable[[Any, Any], Any],
        publish: Callable[[Any, Any, str], None],
        on_error: Callable[[Exception], None] | None = None,
        on_new_model: Callable[[SwapRecord], None] | None = None,
    ) -> None:
        self.holder, self.slot = holder, slot
        self._infer, self._publish, self._on_error = infer, publish, on_error
        self._on_new_model = on_new_model
        self.processed = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="inference", daemon=True)

    def start(self) -> None:
        """Start the inference thread."""
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Finish the frame in progress, then end the thread."""
        self._stop.set()
        self.slot.close()
        self._thread.join(timeout)

    @property
    def stopping(self) -> bool:
        """Whether :meth:`stop` was called."""
        return self._stop.is_set()

    def _run(self) -> None:
        while not self._stop.is_set():
            frame = self.slot.take(timeout=0.5)
            if frame is not None:
                self.run_frame(frame)

    def run_frame(self, frame: Any) -> None:
        """Infer on ``frame`` with the current model and publish the result with its
        version; an error goes to ``on_error`` and the loop goes on."""
        model, version = self.holder.current()
        try:
            self._publish(frame, self._infer(model, frame), version)
        except Exception as exc:  # one bad frame must not end the node
            self.errors += 1
            if self._on_error is not None:
                self._on_error(exc)
            return
        self.processed += 1
        record = self.holder.record_frame(version, time.monotonic())
        if record is not None and self._on_new_model is not None:
            self._on_new_model(record)
