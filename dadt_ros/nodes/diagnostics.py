"""Diagnostics levels of the nodes: what each node knows about its health becomes findings, and the
worst finding sets the level of its one ``diagnostic_msgs/DiagnosticStatus`` (standard layout:
``name``, ``hardware_id``, ``message``, key/values), published on the absolute ``/diagnostics``
that ``diagnostic_aggregator`` and ``rqt_robot_monitor`` read.

The rules live in :func:`inference_findings` and :func:`adaptation_findings` (plain data in,
findings out), so they are tested without a graph; the nodes only gather the facts.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

DIAGNOSTICS_TOPIC = "/diagnostics"
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
#: A node that is active and has had no cloud for longer than this warns (a stale input).
STALE_INPUT_S = 1.0
#: Clouds received within this window give the input rate.
RATE_WINDOW_S = 5.0


@dataclass(frozen=True)
class Finding:
    level: bytes
    message: str


class ArrivalClock:
    """When clouds arrived (``time.monotonic()``), for the staleness and rate checks."""

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        self.window_s = window_s
        self._times: deque[float] = deque()
        self._lock = threading.Lock()
        self.since = time.monotonic()  # the start of waiting: activation, or creation

    def restart(self) -> None:
        """Forget earlier arrivals (the node was activated again)."""
        with self._lock:
            self._times.clear()
            self.since = time.monotonic()

    def add(self, at: float | None = None) -> None:
        with self._lock:
            self._times.append(time.monotonic() if at is None else at)

    def silence_s(self, now: float | None = None) -> float:
        """Seconds since the last cloud (or since waiting began, before the first)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            return now - (self._times[-1] if self._times else self.since)

    def rate_hz(self, now: float | None = None) -> float | None:
        """Clouds per second over the window; None until a whole window has been watched."""
        now = time.monotonic() if now is None else now
        with self._lock:
            while self._times and self._times[0] < now - self.window_s:
                self._times.popleft()
            if now - self.since < self.window_s:
                return None
            return len(self._times) / self.window_s


@dataclass
class InferenceFacts:
    """What the inference node's diagnostics judge."""

    model_loaded: bool
    active: bool
    silence_s: float
    rate_hz: float | None
    expected_rate_hz: float  # 0: not checked
    latency_p95_ms: float
    latency_budget_ms: float  # 0: not checked
    new_inference_errors: int  # since the last report
    last_error: str
    refused_update: str  # why the last model update was refused; "" when the last was taken
    new_tf_fallbacks: int = 0  # detections moved with the newest transform since the last report


def inference_findings(facts: InferenceFacts) -> list[Finding]:
    """ERROR: no model, or inference raised since the last report. WARN: a stale input, an
    input rate under ``expected_rate_hz``, p95 latency over budget, a refused update, frames
    moved to target_frame with the newest transform instead of the one at their stamp."""
    out: list[Finding] = []
    if not facts.model_loaded:
        out.append(Finding(ERROR, "no model loaded"))
    if facts.new_inference_errors:
        out.append(
            Finding(
                ERROR,
                f"{facts.new_inference_errors} inference exception(s): {facts.last_error}",
            )
        )
    if facts.active and facts.silence_s > STALE_INPUT_S:
        out.append(Finding(WARN, f"no cloud for {facts.silence_s:.1f} s"))
    if (
        facts.active
        and facts.expected_rate_hz > 0
        and facts.rate_hz is not None
        and facts.rate_hz < facts.expected_rate_hz
    ):
        out.append(
            Finding(
                WARN,
                f"input rate {facts.rate_hz:.1f} Hz below expected_rate_hz "
                f"{facts.expected_rate_hz:g}",
            )
        )
    if facts.latency_budget_ms > 0 and facts.latency_p95_ms > facts.latency_budget_ms:
        out.append(
            Finding(
                WARN,
                f"p95 latency {facts.latency_p95_ms:.1f} ms over latency_budget_ms "
                f"{facts.latency_budget_ms:g}",
            )
        )
    if facts.refused_update:
        out.append(Finding(WARN, f"refused model update: {facts.refused_update}"))
    if facts.new_tf_fallbacks:
        out.append(
            Finding(
                WARN,
                f"{facts.new_tf_fallbacks} frame(s) moved with the newest transform: TF had none "
                "at their stamp",
            )
        )
    return out


def adaptation_findings(model_loaded: bool, last_run_status: str | None) -> list[Finding]:
    """ERROR: no base model, or the last run's trainer failed. WARN: the last run diverged, or
    its update was refused by the validation gate."""
    out: list[Finding] = []
    if not model_loaded:
        out.append(Finding(ERROR, "no model loaded"))
    if last_run_status == "failed":
        out.append(Finding(ERROR, "the last adaptation run failed"))
    elif last_run_status == "diverged":
        out.append(Finding(WARN, "the last adaptation run diverged"))
    elif last_run_status == "rejected":
        out.append(Finding(WARN, "the last adaptation run was refused by the validation gate"))
    return out


def diagnostic_array(
    stamp: object,
    name: str,
    hardware_id: str,
    findings: list[Finding],
    ok_message: str,
    values: dict[str, str],
) -> DiagnosticArray:
    """One status whose level is the worst finding's; its message lists the findings at that
    level (``ok_message`` when there are none)."""
    level = max((f.level for f in findings), default=OK)
    worst = [f.message for f in findings if f.level == level]
    status = DiagnosticStatus(
        level=level,
        name=name,
        message="; ".join(worst) if worst else ok_message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )
    return DiagnosticArray(header=Header(stamp=stamp), status=[status])


def adaptation_values(status: dict[str, Any]) -> dict[str, str]:
    """The adaptation node's diagnostic key/values from its ``~/status`` dict."""
    runs = status["runs"]
    return {
        "state": status["state"],
        "progress_percent": "" if status["progress"] is None else f"{status['progress']:.1f}",
        "run": status["run"] or "",
        "model_version": status["model_version"],
        "buffer_size": str(status["buffer_size"]),
        "frames_total": str(status["frames_total"]),
        "frames_since_last_run": str(status["frames_since_last_run"]),
        "runs_accepted": str(runs.get("accepted", 0)),
        "runs_rejected": str(runs.get("rejected", 0)),
        "runs_diverged": str(runs.get("diverged", 0)),
        "runs_failed": str(runs.get("failed", 0)),
        "runs_interrupted": str(runs.get("interrupted", 0)),
        "labels_rejected": str(sum(status["rejected_labels"].values())),
        "clouds_rejected": str(sum(status["rejected_clouds"].values())),
        **{f"clouds_rejected/{k}": str(n) for k, n in sorted(status["rejected_clouds"].items())},
        "frames_rejected": str(sum(status["rejected_frames"].values())),
        **{f"frames_rejected/{k}": str(n) for k, n in sorted(status["rejected_frames"].items())},
        "buffer_quarantined": str(sum(status["buffer_quarantined"].values())),
        "unmatched_clouds": str(status["unmatched"]["clouds"]),
        "unmatched_labels": str(status["unmatched"]["labels"]),
        "updates_published": str(status["updates_published"]),
        "last_metrics": json.dumps(status["last_metrics"]),
    }


def adaptation_message(status: dict[str, Any]) -> str:
    """The adaptation node's OK message: the run in progress, or the model it serves."""
    return (
        f"training {status['run']} {status['progress'] or 0:.0f}%"
        if status["state"] == "running"
        else f"idle, serving {status['model_version']}"
    )
