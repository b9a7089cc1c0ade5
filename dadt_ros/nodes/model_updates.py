"""The inference node's model changes, off the data path: ``ModelUpdate`` messages and the
``~/reload`` service are jobs of one *loader* thread (building and validating a detector takes
long enough to stall the cloud callbacks or the worker); ``~/rollback`` answers at once. Every
change goes through the node's :class:`~dadt_ros.runtime.model_holder.ModelHolder`, so a swap
lands between two frames.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from queue import Queue
from typing import Any
from urllib.parse import unquote, urlparse

from dadt_interfaces.msg import ModelUpdate
from std_srvs.srv import Trigger

from dadt_ros.models.checkpoint import CheckpointError
from dadt_ros.runtime.model_holder import ModelHolder, UpdateRefused, checkpoint_version

RELOAD_TIMEOUT_S = 120.0


class ModelUpdates:
    """Applies updates and reloads to ``serving()`` (the node's holder; raises while the node
    is unconfigured) on a loader thread; logs through ``logger``. :attr:`refused_update` says
    why the last update was refused ("" once one is taken)."""

    def __init__(
        self, serving: Callable[[], ModelHolder], checkpoint_path: Path, logger: Any
    ) -> None:
        self.serving, self.checkpoint_path, self._logger = serving, checkpoint_path, logger
        self.refused_update = ""
        self._jobs: Queue[Callable[[], None] | None] = Queue()
        self._loader = threading.Thread(target=self._load, name="model-loader", daemon=True)

    def start(self) -> None:
        self._loader.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Finish the job in progress and end the loader thread."""
        if self._loader.is_alive():
            self._jobs.put(None)
            self._loader.join(timeout_s)

    def _load(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job()
            except Exception as exc:  # the loader must outlive any one bad job
                self._logger.error(f"model loader: {type(exc).__name__}: {exc}")

    def on_update(self, msg: ModelUpdate) -> None:
        """The ``model_update`` subscription's callback: queue the update for the loader."""
        received_at = time.monotonic()
        self._jobs.put(lambda: self._apply_update(msg, received_at))

    def _update_bytes(self, msg: ModelUpdate) -> bytes:
        if len(msg.weights):
            return bytes(msg.weights)
        if not msg.uri:
            return b""  # refused as "empty" by the holder
        parsed = urlparse(msg.uri)
        if parsed.scheme != "file":
            raise self.serving().refuse("uri", f"cannot fetch {msg.uri!r}: only file:// URIs")
        try:
            return Path(unquote(parsed.path)).read_bytes()
        except OSError as exc:
            raise self.serving().refuse("uri", f"cannot read {msg.uri}: {exc}") from exc

    def _apply_update(self, msg: ModelUpdate, received_at: float) -> None:
        version = msg.version or f"unnamed@{msg.header.stamp.sec}"
        holder = self.serving()
        try:
            model, meta = holder.load_update(self._update_bytes(msg), msg.sha256 or None)
        except UpdateRefused as exc:
            self.refused_update = f"{version!r} ({exc.reason})"
            self._logger.error(
                f"refused model update {version!r} ({exc.reason}); still serving "
                f"{holder.current()[1]}: {exc}"
            )
            return
        validated_s = time.monotonic() - received_at
        record = holder.swap(model, version, meta, validated_s=validated_s)
        self.refused_update = ""
        self._logger.info(
            f"swapped model {record.previous_version} -> {version} "
            f"(validated in {1e3 * validated_s:.0f} ms)"
        )

    def _reload(self) -> str:
        holder = self.serving()
        data = self.checkpoint_path.read_bytes()
        started = time.monotonic()
        model, meta = holder.load_update(data)
        version = checkpoint_version(meta, self.checkpoint_path)
        record = holder.swap(
            model, version, meta, kind="reload", validated_s=time.monotonic() - started
        )
        return f"reloaded {self.checkpoint_path}: {record.previous_version} -> {version}"

    def on_reload(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        """``~/reload``: read the checkpoint file again, on the loader, and swap it in."""
        done: Future[str] = Future()

        def job() -> None:
            try:
                done.set_result(self._reload())
            except Exception as exc:  # reported to the caller, not lost with the thread
                done.set_exception(exc)

        self._jobs.put(job)
        try:
            response.message = done.result(RELOAD_TIMEOUT_S)
            response.success = True
        except Exception as exc:
            response.success, response.message = False, f"reload failed: {exc}"
        self._log_answer(response)
        return response

    def on_rollback(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        """``~/rollback``: back to the model served before the last change."""
        try:
            record = self.serving().rollback()
            response.success = True
            response.message = f"rolled back {record.previous_version} -> {record.version}"
        except CheckpointError as exc:
            response.success, response.message = False, str(exc)
        self._log_answer(response)
        return response

    def _log_answer(self, response: Trigger.Response) -> None:
        # Two call sites: rclpy refuses one call site logging at two severities.
        if response.success:
            self._logger.info(response.message)
        else:
            self._logger.warning(response.message)
