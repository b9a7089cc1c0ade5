"""The adaptation node: labelled clouds in, validated detector updates out.

Clouds (``points``) and their labels (``labels``, vision_msgs/Detection3DArray with the cloud's
stamp) are paired by stamp and stored in a persisted buffer as they arrive; a frame is
acknowledged (logged with its stamp) once it is on disk. Every ``train_every_n`` new frames, or
on the ``~/adapt`` service, a DADT finetuning run starts in a worker process
(:mod:`dadt_ros.runtime.adaptation`); a run whose held-out AP is not worse than the current
model's is published as a ``dadt_interfaces/ModelUpdate`` carrying the checkpoint bytes
(reliable, transient local: late joiners and other machines get it without a shared disk) and
becomes the base of the next run. Status: ``/diagnostics`` and ``~/status`` (JSON) at 1 Hz.

Run as ``python -m dadt_ros.nodes.adaptation_node --ros-args --params-file
config/adaptation_node.yaml -p checkpoint:=model.pt``.
"""

from __future__ import annotations

import array
import dataclasses
import errno
import hashlib
import json
import sys
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from dadt_interfaces.msg import ModelUpdate
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from vision_msgs.msg import Detection3DArray

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.ros_types import msg_to_boxes
from dadt_ros.nodes.adapt_action import AdaptActionServer
from dadt_ros.nodes.adaptation_parameters import PARAMETERS
from dadt_ros.nodes.diagnostics import (
    DIAGNOSTICS_TOPIC,
    adaptation_findings,
    adaptation_message,
    adaptation_values,
    diagnostic_array,
)
from dadt_ros.nodes.inputs import (
    SHARED_CHOICES,
    CloudRejected,
    Rejections,
    checkpoint_path,
    declare_parameters,
    decode_cloud,
)
from dadt_ros.nodes.lifecycle import ManagedNode, check_choices, run_managed
from dadt_ros.nodes.qos import cloud_qos, detections_qos, model_update_qos
from dadt_ros.nodes.ros_cloud import stamp_to_ns
from dadt_ros.nodes.transforms import TfListener, TransformError, transform_boxes
from dadt_ros.paths import cache_dir
from dadt_ros.runtime.adaptation import (
    AdaptationBuffer,
    AdaptationConfig,
    AdaptationError,
    AdaptationManager,
    RunOutcome,
    label_problem,
    with_ring_column,
)
from dadt_ros.runtime.stamp_matcher import StampMatcher

NODE_NAME = "dadt_adaptation"
# Relative names: they resolve in the node's namespace and follow remapping (see inference_node).
POINTS_TOPIC = "points"
LABELS_TOPIC = "labels"
UPDATE_TOPIC = "model_update"
STATUS_PERIOD_S = 1.0
INACTIVE_REASON = "the node is not active"  # why ~/adapt and Adapt goals are refused then


class AdaptationConfigError(ValueError):
    """A parameter value the node cannot run with."""


@dataclass
class _Cloud:
    frame_id: str
    points: np.ndarray
    ring: np.ndarray | None


@dataclass
class _Labels:
    frame_id: str
    boxes: np.ndarray
    names: np.ndarray


def _status_qos() -> QoSProfile:
    """Latched: a tool that starts later still gets the last status."""
    return QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )


class AdaptationNode(ManagedNode):
    """See the module docstring. A managed node: ``configure`` checks the parameters and opens
    the buffer and the base model, ``activate`` subscribes and republishes the current update,
    ``deactivate`` unsubscribes (a run in progress goes on), ``cleanup`` and ``shutdown`` stop a
    running worker. :meth:`close` does what ``shutdown`` does; call it before destroying."""

    CONFIGURE_ERRORS = (AdaptationConfigError, AdaptationError, OSError, ValueError)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_parameters(self, PARAMETERS)
        self.manager: AdaptationManager | None = None
        self._lock = threading.Lock()
        # Kinds: cloud, labels, frame (matched, but could not be persisted).
        self.rejections = Rejections(self.get_logger())
        self.duplicates = 0
        self.acknowledged = 0
        self.updates_published = 0
        self._closing = False
        self._configured_services: list[Any] = []
        self.update_pub: Any = None
        self.action: AdaptActionServer | None = None
        self.tf: TfListener | None = None
        self._cloud_frame = ""  # of the last buffered frame, for the mount height from TF
        self.status_pub = self.create_publisher(String, "~/status", _status_qos())
        # Diagnostics run in every state: an unconfigured node reports that it has no model.
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        # Steady clock: with use_sim_time, status must go on when /clock stops or jumps back.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(STATUS_PERIOD_S, self.publish_status, clock=steady)

    @property
    def runs(self) -> AdaptationManager:
        """The run manager, for the callbacks that exist only while the node is configured."""
        if self.manager is None:
            raise AdaptationError("the node is not configured")
        return self.manager

    # --------------------------------------------------------------------- lifecycle

    def _configure(self) -> None:
        check_choices(self.config, SHARED_CHOICES, AdaptationConfigError)
        settings = AdaptationConfig.from_parameters(self.config)
        buffer_dir = Path(self.config["buffer_dir"] or cache_dir() / "adaptation" / "buffer")
        self.buffer = AdaptationBuffer(buffer_dir.expanduser(), self.config["buffer_capacity"])
        self._buffered_stamps = set(self.buffer.stamps())
        self._closing = False
        self.manager = AdaptationManager(
            self.buffer, checkpoint_path(self.config), settings, on_finished=self._on_run_finished
        )
        self.matcher = StampMatcher(
            tolerance_ns=int(self.config["stamp_tolerance_ms"] * 1e6),
            timeout_ns=int(self.config["match_timeout_s"] * 1e9),
        )
        self.update_pub = self.create_lifecycle_publisher(
            ModelUpdate, UPDATE_TOPIC, model_update_qos()
        )
        self._configured_services = [self.create_service(Trigger, "~/adapt", self._on_adapt)]
        self.tf = TfListener(self)
        manager = self.manager
        self.action = AdaptActionServer(
            self,
            start=lambda trigger: self._start(trigger)[0],
            status=manager.status,
            cancel=manager.cancel,
            running=lambda: manager.running,
            refusal=self._refusal,
            steps=settings.steps,
        )
        for note in self.manager.notes:
            self.get_logger().warning(note)
        if self.buffer.quarantined:
            found = ", ".join(f"{n} {k}" for k, n in sorted(self.buffer.quarantined.items()))
            where = self.buffer.directory / "quarantine"
            self.get_logger().warning(f"buffer: quarantined {found} to {where}")
        self.get_logger().info(
            f"configured: {len(self.buffer)} frame(s) buffered in {self.buffer.directory}"
        )

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.manager is not None  # the state machine activates configured nodes only
        # One group for the data: frames are stored one at a time, in arrival order, while the
        # status timer and the service run on the executor's other thread.
        data = MutuallyExclusiveCallbackGroup()
        self.active_subscriptions = [
            self.create_subscription(
                PointCloud2,
                POINTS_TOPIC,
                self._on_cloud,
                cloud_qos(self.config["qos"]),
                callback_group=data,
            ),
            self.create_subscription(
                Detection3DArray,
                LABELS_TOPIC,
                self._on_labels,
                detections_qos(),
                callback_group=data,
            ),
        ]
        result = super().on_activate(state)  # enables the update publisher
        published = self.manager.published()
        if published is not None:
            self._publish_update(published)  # for late joiners of this run of the node
        base, version = self.manager.current()
        settings = self.manager.config
        self.get_logger().info(
            f"ready: {len(self.buffer)} frame(s) buffered in {self.buffer.directory}; "
            f"model {version or 'base'} ({base}); a run every {self.config['train_every_n']} "
            f"frame(s), {settings.method}, {settings.steps} steps"
        )
        return result

    def _release(self) -> None:
        """Stop a running worker (the run counts as interrupted) and drop what configure made."""
        self._closing = True
        if self.manager is not None:
            self.manager.close()  # a goal waiting on the run gets its interrupted outcome
        if self.action is not None:
            self.action.close()
        if self.tf is not None:
            self.tf.destroy()
            self.tf = None
        self.manager, self.action = None, None
        if self.update_pub is not None:
            self.destroy_lifecycle_publisher(self.update_pub)
        for service in self._configured_services:
            self.destroy_service(service)
        self.update_pub, self._configured_services = None, []

    # --------------------------------------------------------------------- frames

    def _reject(self, kind: str, reason: str, detail: str) -> None:
        self.rejections.add(kind, reason, detail)

    def _on_cloud(self, msg: PointCloud2) -> None:
        try:
            points, info = decode_cloud(
                msg, self.config["max_points"], self.config["intensity_mode"]
            )
        except CloudRejected as exc:
            self._reject("cloud", exc.reason, exc.detail)
            return
        stamp = stamp_to_ns(msg.header.stamp)
        pair = self.matcher.add_cloud(stamp, _Cloud(msg.header.frame_id, points, info.ring))
        if pair is not None:
            self._store(stamp, *pair)

    def _on_labels(self, msg: Detection3DArray) -> None:
        boxes, names, _ = msg_to_boxes(msg)
        frame_id = str(msg.header.frame_id)
        problem = label_problem(boxes, names, frame_id)
        if problem is None and any(
            d.header.frame_id and d.header.frame_id != frame_id for d in msg.detections
        ):
            problem = "unknown_frame"
        if problem is not None:
            stamp = stamp_to_ns(msg.header.stamp)
            self._reject("labels", problem, f"stamp {stamp}")
            return
        stamp = stamp_to_ns(msg.header.stamp)
        pair = self.matcher.add_labels(stamp, _Labels(frame_id, boxes, names))
        if pair is not None:
            self._store(stamp, *pair)

    def _store(self, stamp: int, cloud: _Cloud, labels: _Labels) -> None:
        expected = self.config["frame_id"]
        if expected and labels.frame_id != expected:
            detail = f"labels in {labels.frame_id!r}, expected {expected!r} (stamp {stamp})"
            self._reject("labels", "unknown_frame", detail)
            return
        boxes = labels.boxes
        if labels.frame_id != cloud.frame_id:
            try:  # the buffer holds boxes in their cloud's frame: training never sees TF
                if self.tf is None:
                    raise TransformError("no TF listener: the node is not configured")
                matrix = self.tf.lookup(cloud.frame_id, labels.frame_id, stamp)
            except TransformError as exc:
                detail = f"labels in {labels.frame_id!r}, cloud in {cloud.frame_id!r}: {exc}"
                self._reject("labels", "no_transform", detail)
                return
            boxes = transform_boxes(boxes, matrix).astype(labels.boxes.dtype)
        if stamp in self._buffered_stamps:  # a looping replay sends the same frames again
            with self._lock:
                self.duplicates += 1
            return
        frame = LabelledFrame(
            frame_id=str(stamp),
            points=cloud.points,
            boxes=boxes,
            names=labels.names,
            ring=cloud.ring,
            stamp_ns=stamp,
        )
        try:
            seq = self.buffer.add(with_ring_column(frame))
        except OSError as exc:  # e.g. ENOSPC: not acknowledged, the buffer is left as it was
            reason = "disk_full" if exc.errno == errno.ENOSPC else "write_failed"
            self._reject("frame", reason, f"stamp {stamp}: {exc}")
            return
        self._cloud_frame = cloud.frame_id
        self._buffered_stamps.add(stamp)
        if len(self._buffered_stamps) > 2 * self.buffer.capacity:
            self._buffered_stamps = set(self.buffer.stamps())
        with self._lock:
            self.acknowledged += 1
        self.get_logger().info(
            f"acknowledged frame seq={seq} stamp={stamp} ({len(boxes)} boxes, "
            f"{len(self.buffer)} buffered)"
        )
        if self.runs.due(self.config["train_every_n"]):
            try:
                self._start("every_n")
            except AdaptationError as exc:  # e.g. no frame held out yet: retried next frame
                self.rejections.warn("start", f"no run started: {exc}")

    # --------------------------------------------------------------------- runs

    def _mount_height_from_tf(self) -> None:
        """With ground_frame set and target_mount_height 0 (estimate), the next run's mount
        height is the clouds' frame's height above the road from TF, where TF knows it."""
        ground, manager = self.config["ground_frame"], self.runs
        if not ground or self.config["target_mount_height"] or not self._cloud_frame:
            return
        try:
            if self.tf is None:
                raise TransformError("no TF listener: the node is not configured")
            height = float(self.tf.lookup(ground, self._cloud_frame)[2, 3])
        except TransformError as exc:
            self.rejections.warn("tf", f"mount height estimated from the clouds, not TF: {exc}")
            return
        manager.config = dataclasses.replace(manager.config, target_mount_height=height)
        self.get_logger().info(
            f"target_mount_height {height:.3f} m from TF ({ground} -> {self._cloud_frame})"
        )

    def _refusal(self) -> str | None:
        """Why a run requested now (``~/adapt``, an Adapt goal) is refused; None: it may start.
        Only an active node takes requests: an inactive one is paused by its manager."""
        return None if self.active else INACTIVE_REASON

    def _start(self, trigger: str) -> tuple[str, str]:
        """Start a run: its version and what was logged about it."""
        refusal = self._refusal()
        if refusal is not None:
            raise AdaptationError(f"no run started: {refusal}")
        self._mount_height_from_tf()
        version = self.runs.start(trigger)
        status = self.runs.status()
        parts = status.get("run_frames") or {}
        message = (
            f"started {version} ({trigger}): {parts.get('train')} frames to train, "
            f"{parts.get('val')} held out"
        )
        self.get_logger().info(message)
        return version, message

    def _on_adapt(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        try:
            response.message = self._start("service")[1]
            response.success = True
        except AdaptationError as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().warning(f"~/adapt: {exc}")
        return response

    def _on_run_finished(self, outcome: RunOutcome) -> None:
        """Runs on the manager's supervising thread."""
        if self.action is not None:
            self.action.finished(outcome)
        log = self.get_logger()
        text = f"{outcome.version} {outcome.status} after {outcome.seconds:.1f} s: {outcome.reason}"
        if outcome.status == "accepted":
            log.info(text)
        elif outcome.status in ("rejected", "interrupted"):
            log.warning(text)
        else:
            log.error(text)
        if self._closing or not self.context.ok():
            return
        if outcome.status == "accepted":
            self._publish_update(outcome)
        self.publish_status()

    def _publish_update(self, outcome: RunOutcome) -> None:
        data = Path(outcome.checkpoint).read_bytes()
        sha256 = hashlib.sha256(data).hexdigest()
        if sha256 != outcome.sha256:
            self.get_logger().error(
                f"{outcome.checkpoint} changed on disk since {outcome.version} was validated; "
                "not publishing it"
            )
            return
        msg = ModelUpdate(
            header=Header(stamp=self.get_clock().now().to_msg()),
            version=outcome.version,
            parent_version=outcome.parent_version,
            sha256=sha256,
            metrics_json=json.dumps(outcome.metrics()),
            uri="",
            # array.array is the field's own type: assigning it skips a per-byte check.
            weights=array.array("B", data),
        )
        self.update_pub.publish(msg)
        with self._lock:
            self.updates_published += 1
        self.get_logger().info(
            f"published model update {outcome.version} (parent {outcome.parent_version}, "
            f"{len(data)} bytes, sha256 {sha256[:12]}...)"
        )

    # --------------------------------------------------------------------- status

    def status(self) -> dict[str, Any]:
        """Everything ``~/status`` reports (JSON-ready)."""
        out = self.runs.status()
        counts = self.matcher.counts
        pending_clouds, pending_labels = self.matcher.pending()
        with self._lock:
            out.update(
                buffer_size=len(self.buffer),
                frames_total=self.buffer.total_added,
                train_every_n=self.config["train_every_n"],
                acknowledged=self.acknowledged,
                duplicates=self.duplicates,
                rejected_labels=self.rejections.counts("labels"),
                rejected_clouds=self.rejections.counts("cloud"),
                rejected_frames=self.rejections.counts("frame"),
                buffer_quarantined=dict(self.buffer.quarantined),
                unmatched={"clouds": counts.expired_clouds, "labels": counts.expired_labels},
                matcher=asdict(counts),
                pending={"clouds": pending_clouds, "labels": pending_labels},
                updates_published=self.updates_published,
                val_fraction=self.config["val_fraction"],
                metric=self.config["metric"],
                base_checkpoint=str(self.runs.base_checkpoint),
            )
        last = out.get("last_run") or {}
        out["last_metrics"] = {
            key: last.get(key) for key in ("version", "status", "reason", "val_ap", "base_ap")
        }
        return out

    def publish_status(self) -> None:
        if self.manager is None:  # unconfigured: no buffer, no base model
            self.diagnostics_pub.publish(
                diagnostic_array(
                    self.get_clock().now().to_msg(),
                    f"{self.get_name()}: adaptation",
                    self.get_fully_qualified_name(),
                    adaptation_findings(False, None),
                    "unconfigured",
                    {"state": "unconfigured", "model_version": ""},
                )
            )
            return
        status = self.status()
        self.status_pub.publish(String(data=json.dumps(status)))
        values, message = adaptation_values(status), adaptation_message(status)
        self.diagnostics_pub.publish(
            diagnostic_array(
                self.get_clock().now().to_msg(),
                f"{self.get_name()}: adaptation",
                self.get_fully_qualified_name(),
                adaptation_findings(True, status["last_metrics"].get("status")),
                message,
                values,
            )
        )


def main(args: list[str] | None = None) -> int:
    # Three threads: an Adapt goal holds one while its run goes, a cancel needs another.
    errors = (AdaptationConfigError, ParameterException)
    return run_managed(AdaptationNode, NODE_NAME, args, errors, threads=3)


if __name__ == "__main__":
    sys.exit(main())
