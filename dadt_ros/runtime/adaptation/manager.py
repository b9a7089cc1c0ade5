"""The run manager: starts a training run in a worker process on a snapshot of the buffer,
watches its log, applies the gate to what it reports, and keeps the published chain and counts
in ``state.json`` so a node restarted after kill -9 carries on where it was."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from dadt_ros.compute.threads import resolve_threads, worker_threads
from dadt_ros.runtime.adaptation.config import AdaptationConfig, AdaptationError
from dadt_ros.runtime.adaptation.files import (
    JOB_FILE,
    OUTCOME_FILE,
    STATE_FILE,
    WORKER_LOG,
    checkpoint_problem,
    file_sha256,
    log_tail,
    write_json,
)
from dadt_ros.runtime.adaptation.gate import validation_gate
from dadt_ros.runtime.adaptation.held_out import AdaptationBuffer
from dadt_ros.runtime.adaptation.training_log import TrainingLog, read_training_log

#: The worker imports these by name (``module:function``): the node process never loads torch.
#: test/test_layers.py counts such a string as an import of its module.
TUNER = "dadt_ros.dadt.tuner:finetune"
SCORER = "dadt_ros.runtime.adaptation_worker:checkpoint_score"
HISTORY = 20

#: Outcome statuses; only "accepted" runs are published.
STATUSES: tuple[str, ...] = ("accepted", "rejected", "diverged", "failed", "interrupted")


@dataclass
class RunOutcome:
    """How one run ended. ``checkpoint`` is the published file when accepted."""

    run: int
    version: str
    status: str
    reason: str
    trigger: str = ""
    parent_version: str = ""
    val_ap: float | None = None
    base_ap: float | None = None
    train_frames: int = 0
    val_frames: int = 0
    steps: int = 0
    max_grad_norm: float = 0.0
    seconds: float = 0.0
    checkpoint: str = ""
    sha256: str = ""

    def metrics(self) -> dict[str, Any]:
        """The ``metrics_json`` of a model update."""
        return {
            "val_ap": self.val_ap,
            "base_ap": self.base_ap,
            "train_frames": self.train_frames,
            "val_frames": self.val_frames,
            "steps": self.steps,
            "seconds": round(self.seconds, 3),
            "max_grad_norm": self.max_grad_norm,
        }


@dataclass
class _Run:
    run: int
    version: str
    trigger: str
    directory: Path
    train_frames: int
    val_frames: int
    started: float = field(default_factory=time.monotonic)
    process: subprocess.Popen[bytes] | None = None
    log: TrainingLog = field(default_factory=TrainingLog)
    stop_reason: tuple[str, str] | None = None  # (status, reason) when the parent ends it


class AdaptationManager:
    """Starts runs on ``buffer`` one at a time, gates them, and keeps the published chain.

    ``tuner`` and ``scorer`` are ``"module:function"`` names imported by the worker (the
    worker's sys.path gets ``python_path`` first): ``tuner(init, frames, FinetuneConfig,
    out_dir, val_frames=..., progress=False)`` as :func:`dadt_ros.dadt.tuner.finetune`, and
    ``scorer(checkpoint, frames, metric) -> AP`` as :func:`checkpoint_score`. ``on_finished``
    is called with each :class:`RunOutcome` from the run's supervising thread.
    """

    def __init__(
        self,
        buffer: AdaptationBuffer,
        base_checkpoint: str | Path,
        config: AdaptationConfig,
        *,
        state_dir: str | Path | None = None,
        tuner: str = TUNER,
        scorer: str = SCORER,
        python_path: Iterable[str] = (),
        on_finished: Callable[[RunOutcome], None] | None = None,
        poll_s: float = 0.25,
    ) -> None:
        self.buffer = buffer
        self.base_checkpoint = Path(base_checkpoint)
        if not self.base_checkpoint.is_file():
            raise FileNotFoundError(f"base checkpoint {self.base_checkpoint} does not exist")
        self.config = config
        self.state_dir = Path(state_dir) if state_dir else buffer.directory / "adaptation"
        self.tuner, self.scorer = tuner, scorer
        self.python_path = [str(p) for p in python_path]
        self.on_finished = on_finished
        self.poll_s = poll_s
        self.notes: list[str] = []  # what loading the state found, for the node to log
        self._lock = threading.Lock()
        self._run: _Run | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._finished = threading.Condition(self._lock)
        (self.state_dir / "runs").mkdir(parents=True, exist_ok=True)
        (self.state_dir / "published").mkdir(parents=True, exist_ok=True)
        self._state = self._load_state()

    # ----------------------------------------------------------------- state

    def _load_state(self) -> dict[str, Any]:
        path = self.state_dir / STATE_FILE
        root = {"path": str(self.base_checkpoint), "sha256": file_sha256(self.base_checkpoint)}
        state: dict[str, Any] = {
            "next_run": 1,
            "frames_at_last_run": 0,
            "frames_before_run": 0,
            "running": None,
            "root": root,
            "current": None,
            "counts": dict.fromkeys(STATUSES, 0),
            "history": [],
        }
        if path.exists():
            try:
                state.update(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, ValueError) as exc:
                self.notes.append(f"ignored unreadable {path} ({exc}); starting afresh")
        if state["root"] != root:
            self.notes.append(
                f"base checkpoint changed ({state['root'].get('path')} -> {root['path']}): "
                "the chain of published models starts again from it"
            )
            state.update(root=root, current=None)
        current = state["current"]
        if current and not (self.state_dir / current["checkpoint"]).is_file():
            self.notes.append(f"published {current['version']} is missing; back to the base")
            state["current"] = None
        running = state["running"]
        if running:
            # Killed mid-run: the frames that started it have not been used yet.
            state["frames_at_last_run"] = state["frames_before_run"]
            outcome = RunOutcome(
                running["run"],
                running["version"],
                "interrupted",
                "the node stopped during the run",
                trigger=running.get("trigger", ""),
            )
            self._remember(state, outcome)
            shutil.rmtree(self.state_dir / "runs" / running["version"], ignore_errors=True)
            self.notes.append(f"run {running['version']} was interrupted by a restart")
            state["running"] = None
        write_json(path, state)
        return state

    def _save(self) -> None:
        write_json(self.state_dir / STATE_FILE, self._state)

    @staticmethod
    def _remember(state: dict[str, Any], outcome: RunOutcome) -> None:
        state["counts"][outcome.status] = state["counts"].get(outcome.status, 0) + 1
        state["history"] = [*state["history"], asdict(outcome)][-HISTORY:]

    # ----------------------------------------------------------------- queries

    @property
    def running(self) -> bool:
        """Whether a run is going."""
        with self._lock:
            return self._run is not None

    def frames_since_last_run(self) -> int:
        """Frames buffered since the last run started."""
        with self._lock:
            return self.buffer.total_added - int(self._state["frames_at_last_run"])

    def due(self, every_n: int) -> bool:
        """A run should start: ``every_n`` > 0 new frames since the last, enough buffered,
        and none running."""
        return (
            every_n > 0
            and not self.running
            and self.frames_since_last_run() >= every_n
            and len(self.buffer) >= self.config.min_frames
        )

    def current(self) -> tuple[Path, str | None]:
        """The checkpoint the next run starts from and its version (None: the base model,
        whose version the worker reads from the file)."""
        with self._lock:
            return self._base()

    def _base(self) -> tuple[Path, str | None]:
        current = self._state["current"]
        if current is None:
            return self.base_checkpoint, None
        return self.state_dir / current["checkpoint"], current["version"]

    def published(self) -> RunOutcome | None:
        """The outcome of the run whose weights are the current model (None: the base)."""
        with self._lock:
            current = self._state["current"]
        if current is None:
            return None
        outcome = RunOutcome(**current["outcome"])
        outcome.checkpoint = str(self.state_dir / current["checkpoint"])  # the dir may move
        return outcome

    def status(self) -> dict[str, Any]:
        """JSON-ready: state, progress, counts, last outcome, the current model."""
        with self._lock:
            run = self._run
            state = self._state
            current = state["current"]
            out: dict[str, Any] = {
                "state": "running" if run else "idle",
                "progress": None,
                "run": run.version if run else None,
                "runs": dict(state["counts"]),
                "last_run": state["history"][-1] if state["history"] else None,
                "model_version": current["version"] if current else "base",
                "frames_since_last_run": self.buffer.total_added - state["frames_at_last_run"],
            }
            if run is not None:
                out["progress"] = round(min(100.0, 100.0 * run.log.steps / self.config.steps), 1)
                out.update(step=run.log.steps, loss=run.log.loss, val_ap=run.log.val_ap)
                out["run_frames"] = {"train": run.train_frames, "val": run.val_frames}
                out["run_seconds"] = round(time.monotonic() - run.started, 1)
                out["pid"] = run.process.pid if run.process else None
        return out

    # ----------------------------------------------------------------- runs

    def start(self, trigger: str = "manual") -> str:
        """Start a run in the background; returns its version. :class:`AdaptationError` when
        one is running or the buffer holds too few frames for both parts."""
        with self._lock:
            if self._closing.is_set():
                raise AdaptationError("the manager is closing")
            if self._run is not None:
                raise AdaptationError(f"run {self._run.version} is still going")
            buffered = len(self.buffer)
            if buffered < self.config.min_frames:
                raise AdaptationError(
                    f"{buffered} frame(s) buffered, a run needs min_frames={self.config.min_frames}"
                )
            number = int(self._state["next_run"])
            version = f"adapt-{number:04d}"
            directory = self.state_dir / "runs" / version
            shutil.rmtree(directory, ignore_errors=True)
            n_train, n_val = self.buffer.snapshot(directory / "frames", self.config.val_fraction)
            if n_train < 1 or n_val < 1:
                shutil.rmtree(directory, ignore_errors=True)
                raise AdaptationError(
                    f"{buffered} buffered frames split into {n_train} to train and {n_val} "
                    "held out; a run needs one of each (buffer more frames)"
                )
            run = _Run(number, version, trigger, directory, n_train, n_val)
            self._state.update(
                next_run=number + 1,
                frames_before_run=self._state["frames_at_last_run"],
                frames_at_last_run=self.buffer.total_added,
                running={"run": number, "version": version, "trigger": trigger},
            )
            self._save()
            write_json(directory / JOB_FILE, self._job(run, *self._base()))
            self._run = run
            # The thread that forks the worker lives as long as it: the worker's parent-death
            # signal is tied to that thread (prctl(2)).
            self._thread = threading.Thread(
                target=self._supervise, args=(run,), name=f"adapt-{number}", daemon=True
            )
            self._thread.start()
        return version

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until no run is going; False on timeout."""
        with self._finished:
            return self._finished.wait_for(lambda: self._run is None, timeout)

    def cancel(self, version: str) -> bool:
        """Stop run ``version`` if it is the one going (it ends as interrupted, "cancelled");
        False when it is not running."""
        with self._lock:
            run = self._run
            if run is None or run.version != version or run.stop_reason is not None:
                return False
            run.stop_reason = ("interrupted", "cancelled")
        return True

    def close(self, timeout: float = 10.0) -> None:
        """Stop a running worker (its run counts as interrupted) and wait for it."""
        self._closing.set()
        with self._lock:
            run, thread = self._run, self._thread
        if run is not None and run.stop_reason is None:
            run.stop_reason = ("interrupted", "the node stopped during the run")
        if thread is not None:
            thread.join(timeout)

    def _job(self, run: _Run, base: Path, base_version: str | None) -> dict[str, Any]:
        return {
            "run": run.run,
            "version": run.version,
            "parent_pid": os.getpid(),
            "base_checkpoint": str(base),
            "base_version": base_version,
            "frames_dir": str(run.directory / "frames"),
            "out_dir": str(run.directory / "train"),
            "output": str(run.directory / f"{run.version}.pt"),
            "finetune": self.config.finetune_options(),
            "metric": self.config.metric,
            "threads": self._worker_threads(),
            "nice": self.config.worker_nice,
            "precision": self.config.precision,
            "device": self.config.device,
            "tuner": self.tuner,
            "scorer": self.scorer,
        }

    def _worker_threads(self) -> int:
        return resolve_threads(self.config.worker_threads, worker_threads())

    def _spawn(self, run: _Run) -> subprocess.Popen[bytes]:
        job_path = run.directory / JOB_FILE
        env = dict(os.environ)
        threads = str(self._worker_threads())
        env.update(OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads, PYTHONUNBUFFERED="1")
        if self.python_path:
            env["PYTHONPATH"] = os.pathsep.join(
                [*self.python_path, *filter(None, [env.get("PYTHONPATH")])]
            )
        with (run.directory / WORKER_LOG).open("wb") as log:
            # Own session: a Ctrl-C meant for the node does not reach the worker directly.
            return subprocess.Popen(
                [sys.executable, "-m", "dadt_ros.runtime.adaptation_worker", str(job_path)],
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def _supervise(self, run: _Run) -> None:
        try:
            outcome = self._execute(run)
        except Exception as exc:  # the supervisor itself failed: report, never hang
            outcome = RunOutcome(run.run, run.version, "failed", f"{type(exc).__name__}: {exc}")
        outcome.trigger = run.trigger
        outcome.train_frames, outcome.val_frames = run.train_frames, run.val_frames
        outcome.seconds = time.monotonic() - run.started
        outcome.steps, outcome.max_grad_norm = run.log.steps, run.log.max_grad_norm
        with self._lock:
            if outcome.status == "interrupted":
                self._state["frames_at_last_run"] = self._state["frames_before_run"]
            if outcome.status == "accepted":
                self._state["current"] = {
                    "version": outcome.version,
                    "checkpoint": str(Path(outcome.checkpoint).relative_to(self.state_dir)),
                    "sha256": outcome.sha256,
                    "outcome": asdict(outcome),
                }
            self._remember(self._state, outcome)
            self._state["running"] = None
            self._save()
        shutil.rmtree(run.directory, ignore_errors=True)
        try:
            if self.on_finished is not None:
                self.on_finished(outcome)
        finally:  # wait() returns once the outcome has been handled
            with self._lock:
                self._run = None
                self._finished.notify_all()

    def _execute(self, run: _Run) -> RunOutcome:
        run.process = process = self._spawn(run)
        limit = self.config.max_grad_norm
        while process.poll() is None:
            run.log = read_training_log(run.directory, limit)
            if run.log.exploded is not None and run.stop_reason is None:
                step, norm = run.log.exploded
                run.stop_reason = (
                    "diverged",
                    f"grad_norm {norm:.3g} at step {step} exceeds max_grad_norm {limit:g}",
                )
            if run.stop_reason is not None:
                _end(process)
                return RunOutcome(run.run, run.version, *run.stop_reason)
            time.sleep(self.poll_s)
        run.log = read_training_log(run.directory, limit)
        if run.stop_reason is not None:  # asked to stop just as it ended
            return RunOutcome(run.run, run.version, *run.stop_reason)
        outcome_path = run.directory / OUTCOME_FILE
        # A worker that did not exit 0 (killed, out of memory, crashed) is not trusted, even if
        # it left a result: whatever it wrote last may be incomplete.
        if process.returncode != 0 or not outcome_path.exists():
            tail = log_tail(run.directory / WORKER_LOG)
            return RunOutcome(
                run.run, run.version, "failed", f"{_exit_reason(process.returncode)}: {tail}"
            )
        try:
            result = json.loads(outcome_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            return RunOutcome(run.run, run.version, "failed", f"unreadable worker result: {exc}")
        outcome = RunOutcome(
            run.run,
            run.version,
            result["status"],
            result.get("reason", ""),
            parent_version=result.get("base_version") or "",
            val_ap=result.get("val_ap"),
            base_ap=result.get("base_ap"),
        )
        if outcome.status != "trained":
            return outcome
        if run.log.exploded is not None:  # finished between two polls
            step, norm = run.log.exploded
            outcome.status = "diverged"
            outcome.reason = f"grad_norm {norm:.3g} at step {step} exceeds max_grad_norm {limit:g}"
            return outcome
        decision = validation_gate(
            float(result["val_ap"]),
            float(result["base_ap"]),
            self.config.tolerance_ap,
            int(result.get("val_objects", 0)),
        )
        outcome.status = "accepted" if decision.accepted else "rejected"
        outcome.reason = decision.reason
        if decision.accepted:
            checkpoint = Path(result["checkpoint"])
            problem = checkpoint_problem(checkpoint, result.get("checkpoint_sha256"))
            if problem is not None:
                outcome.status, outcome.reason = "failed", problem
                return outcome
            target = self.state_dir / "published" / f"{run.version}.pt"
            os.replace(checkpoint, target)
            outcome.checkpoint = str(target)
            outcome.sha256 = file_sha256(target)
        return outcome


def _exit_reason(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"worker killed by {name} before it finished"
    if code == 0:
        return "worker exited 0 without a result"
    return f"worker exited with code {code} and no result"


def _end(process: subprocess.Popen[bytes], grace_s: float = 5.0) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(grace_s)
