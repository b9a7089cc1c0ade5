"""The adaptation node's ``dadt_interfaces/action/Adapt`` server: a goal starts one adaptation run
on the buffered frames, feedback follows it (step, loss, the last validation AP), a cancel stops
its trainer, and the result is how the run ended (accepted, rejected, diverged, failed or
interrupted) with its metrics.

One goal at a time: a goal that arrives while a run is going (started by a goal, by
``train_every_n`` or by the ``~/adapt`` Trigger) is rejected, as the Trigger refuses it. So is
a goal the node refuses for its own reason (``refusal``: while the lifecycle node is inactive);
the action protocol carries no reason with a rejection, so the reason is logged.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from dadt_interfaces.action import Adapt
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node

from dadt_ros.runtime.adaptation import AdaptationError, RunOutcome

ACTION_NAME = "~/adapt"
FEEDBACK_PERIOD_S = 0.5
KEPT_OUTCOMES = 16  # outcomes of recent runs, for goals whose run ends between two polls
NAN = float("nan")


def _number(value: Any) -> float:
    return NAN if value is None else float(value)


def feedback_of(status: dict[str, Any], steps: int) -> Adapt.Feedback:
    """Feedback from the manager's status of the running run."""
    return Adapt.Feedback(
        step=int(status.get("step") or 0),
        steps=steps,
        loss=_number(status.get("loss")),
        val_ap=_number(status.get("val_ap")),
        progress_percent=float(status.get("progress") or 0.0),
    )


def result_of(outcome: RunOutcome) -> Adapt.Result:
    return Adapt.Result(
        status=outcome.status,
        reason=outcome.reason,
        version=outcome.version,
        parent_version=outcome.parent_version,
        val_ap=_number(outcome.val_ap),
        base_ap=_number(outcome.base_ap),
        train_frames=outcome.train_frames,
        val_frames=outcome.val_frames,
        steps=outcome.steps,
        seconds=outcome.seconds,
        metrics_json=json.dumps(outcome.metrics()),
    )


class AdaptActionServer:
    """The action on ``node``. ``start(trigger) -> version``, ``status() -> dict`` and
    ``cancel(version) -> bool`` are the node's (its manager's); the node passes every finished
    run to :meth:`finished`."""

    def __init__(
        self,
        node: Node,
        *,
        start: Callable[[str], str],
        status: Callable[[], dict[str, Any]],
        cancel: Callable[[str], bool],
        running: Callable[[], bool],
        refusal: Callable[[], str | None] = lambda: None,
        steps: int,
    ) -> None:
        self._start, self._status, self._cancel, self._running = start, status, cancel, running
        self._refusal = refusal
        self._steps = steps
        self._outcomes: OrderedDict[str, RunOutcome] = OrderedDict()
        self._changed = threading.Condition()
        self._closing = False
        self._logger = node.get_logger()
        # Reentrant: a cancel request is served while the goal's execute callback waits.
        self.server = ActionServer(
            node,
            Adapt,
            ACTION_NAME,
            execute_callback=self._execute,
            goal_callback=self._on_goal,
            cancel_callback=lambda _goal: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup(),
        )

    def finished(self, outcome: RunOutcome) -> None:
        with self._changed:
            self._outcomes[outcome.version] = outcome
            while len(self._outcomes) > KEPT_OUTCOMES:
                self._outcomes.popitem(last=False)
            self._changed.notify_all()

    def close(self) -> None:
        """Wake waiting goals (their runs are being stopped) and destroy the server."""
        with self._changed:
            self._closing = True
            self._changed.notify_all()
        self.server.destroy()

    def _on_goal(self, _goal: Any) -> GoalResponse:
        refusal = self._refusal()
        if refusal is not None:
            self._logger.warning(f"Adapt goal rejected: {refusal}")
            return GoalResponse.REJECT
        if self._running():
            self._logger.warning("Adapt goal rejected: a run is going")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _wait_outcome(self, version: str, timeout: float) -> RunOutcome | None:
        with self._changed:
            self._changed.wait_for(lambda: version in self._outcomes or self._closing, timeout)
            return self._outcomes.pop(version, None)

    def _execute(self, goal: ServerGoalHandle) -> Adapt.Result:
        try:
            version = self._start("action")
        except AdaptationError as exc:
            goal.abort()
            return Adapt.Result(
                status=Adapt.Result.FAILED, reason=str(exc), val_ap=NAN, base_ap=NAN
            )
        cancelled = False
        outcome = None
        while outcome is None:
            if goal.is_cancel_requested and not cancelled:
                cancelled = self._cancel(version)
            status = self._status()
            if status.get("run") == version:
                goal.publish_feedback(feedback_of(status, self._steps))
            outcome = self._wait_outcome(version, FEEDBACK_PERIOD_S)
            if outcome is None and self._closing:
                goal.abort()
                return Adapt.Result(
                    status=Adapt.Result.INTERRUPTED,
                    reason="the node stopped during the run",
                    version=version,
                    val_ap=NAN,
                    base_ap=NAN,
                )
        result = result_of(outcome)
        if cancelled and outcome.status == Adapt.Result.INTERRUPTED:
            goal.canceled()
        elif outcome.status in (Adapt.Result.FAILED, Adapt.Result.INTERRUPTED):
            goal.abort()
        else:  # accepted, rejected, diverged: the run ended with a decision
            goal.succeed()
        return result
