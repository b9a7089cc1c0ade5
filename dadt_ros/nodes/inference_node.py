"""The online detector: PointCloud2 in, vision_msgs/Detection3DArray and markers out, with models
swapped in while it runs.

Threads, and why: the subscription callback only decodes and validates a cloud and drops it into a
:class:`~dadt_ros.runtime.latest_slot.LatestSlot`; one *worker* thread runs the model on the newest
cloud, so a slow frame never queues latency up (clouds overtaken in the slot are counted as
dropped, ``superseded``). A *loader* thread (:mod:`dadt_ros.nodes.model_updates`) validates
model updates (``dadt_interfaces/ModelUpdate``) and reloads: building a detector takes long
enough to stall either of the others. The worker picks the current model at the start of each
frame, so a swap lands between two frames and none is lost. Cloud checks, shared parameters and
counted rejections are :mod:`dadt_ros.nodes.inputs`', the adaptation node's too.

Run as ``python -m dadt_ros.nodes.inference_node --ros-args --params-file
config/inference_node.yaml -p checkpoint:=model.pt``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from dadt_interfaces.msg import ModelUpdate
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from vision_msgs.msg import Detection3DArray
from visualization_msgs.msg import MarkerArray

from dadt_ros.beams.mounting import HeightShiftedModel
from dadt_ros.compute.device import DeviceChoice
from dadt_ros.compute.options import BACKENDS, HELP
from dadt_ros.compute.precision import PRECISIONS
from dadt_ros.compute.threads import INFERENCE_CORES_MAX, inference_threads, threads_status
from dadt_ros.data.frame import Detections
from dadt_ros.models.checkpoint import CheckpointError
from dadt_ros.models.serving import serving_summary
from dadt_ros.nodes.diagnostics import (
    DIAGNOSTICS_TOPIC,
    ArrivalClock,
    InferenceFacts,
    diagnostic_array,
    inference_findings,
)
from dadt_ros.nodes.inputs import (
    SHARED_CHOICES,
    SHARED_PARAMETERS,
    CloudRejected,
    ComputeParameterError,
    Rejections,
    apply_node_compute,
    checkpoint_path,
    declare_parameters,
    decode_cloud,
    device_values,
    option_parameter,
)
from dadt_ros.nodes.lifecycle import ManagedNode, check_choices, parameter_descriptor, run_managed
from dadt_ros.nodes.markers import detections_to_markers, marker_lifetime_s
from dadt_ros.nodes.model_updates import ModelUpdates
from dadt_ros.nodes.qos import cloud_qos, detections_qos, model_update_qos
from dadt_ros.nodes.ros_cloud import detections_to_ros, stamp_to_ns
from dadt_ros.nodes.transforms import TfListener, TransformError, transform_boxes
from dadt_ros.runtime.latency import LatencyStats
from dadt_ros.runtime.latest_slot import LatestSlot
from dadt_ros.runtime.model_holder import (
    InferenceWorker,
    ModelHolder,
    SwapRecord,
)
from dadt_ros.sensors import PROFILES

NODE_NAME = "dadt_inference"
# Relative names: they resolve in the node's namespace (__ns:=/robot1 gives /robot1/points) and
# are moved with remapping (-r points:=/lidar/front), as ROS users expect.
POINTS_TOPIC = "points"
DETECTIONS_TOPIC = "detections"
MARKERS_TOPIC = "markers"
UPDATE_TOPIC = "model_update"
DIAGNOSTICS_PERIOD_S = 1.0
#: Why a decoded cloud was dropped without detections (``dropped/<reason>`` in diagnostics).
SUPERSEDED = "superseded"  # a newer cloud replaced it in the slot while the worker was busy
INACTIVE = "inactive"  # its detections were ready after the node was deactivated


class InferenceConfigError(ValueError):
    """A parameter value the node cannot run with."""


@dataclass
class CloudFrame:
    """A decoded cloud waiting for the worker."""

    header: Header
    points: np.ndarray
    received_at: float  # time.monotonic() in the subscription callback


#: name -> (default, descriptor). score_threshold may be changed while running.
PARAMETERS: dict[str, tuple[Any, ParameterDescriptor]] = {
    **SHARED_PARAMETERS,
    "score_threshold": (
        0.3,
        parameter_descriptor("Minimum detection score", float_range=(0.0, 1.0), read_only=False),
    ),
    "device": option_parameter("device"),  # the adaptation node's, from the same definition
    "precision": ("auto", parameter_descriptor(HELP["precision"], choices=PRECISIONS)),
    "backend": ("auto", parameter_descriptor(HELP["backend"], choices=BACKENDS)),
    "threads": (
        0,
        parameter_descriptor(
            HELP["threads"] + f"; auto: up to {INFERENCE_CORES_MAX} of the cores it may use",
            int_range=(0, 256),
        ),
    ),
    "z_shift": (
        0.0,
        parameter_descriptor(
            "Metres added to every cloud's z before the model and taken off its boxes: this "
            "LiDAR's height above the road minus the model's training sensor's (0.58 for a "
            "Waymo-64 under the shipped Pandar40 model; `dadt eval --z-shift auto` estimates it)",
            float_range=(-5.0, 5.0),
        ),
    ),
    "target_frame": (
        "",
        parameter_descriptor(
            "TF frame of the published detections and markers; '' = each cloud's own"
        ),
    ),
    "ground_frame": (
        "",
        parameter_descriptor(
            "TF frame whose z = 0 is the road (base_footprint; base_link where it lies on the "
            "ground). Set: z_shift is the cloud frame's height in it minus the model's sensor's, "
            "from TF; '' = the z_shift parameter"
        ),
    ),
    "expected_rate_hz": (
        0.0,
        parameter_descriptor(
            "Diagnostics warn when fewer clouds than this arrive per second; 0 = not checked",
            float_range=(0.0, 1000.0),
            read_only=False,
        ),
    ),
    "latency_budget_ms": (
        0.0,
        parameter_descriptor(
            "Diagnostics warn when p95 cloud-to-detections latency exceeds this; 0 = not checked",
            float_range=(0.0, 1e5),
            read_only=False,
        ),
    ),
}


def swap_entry(record: SwapRecord) -> dict[str, Any]:
    """One model change as the ``swaps_json`` diagnostic lists it."""
    gap_ms = None if record.gap_s is None else round(1e3 * record.gap_s, 1)
    return {
        "from": record.previous_version,
        "to": record.version,
        "kind": record.kind,
        "validated_ms": round(1e3 * record.validated_s),
        "gap_ms": gap_ms,
    }


class InferenceNode(ManagedNode):
    """See the module docstring. A managed node: ``configure`` checks the parameters and loads
    the model, ``activate`` subscribes (publishers send only while active), ``deactivate``
    unsubscribes, ``cleanup`` and ``shutdown`` stop the threads and drop the model.
    :meth:`close` does what ``shutdown`` does; call it before destroying the node."""

    CONFIGURE_ERRORS = (InferenceConfigError, ComputeParameterError, CheckpointError, OSError)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_parameters(self, PARAMETERS)
        self.checkpoint_path = checkpoint_path(self.config)
        self.holder: ModelHolder | None = None
        self.device: DeviceChoice | None = None  # what the device parameter resolved to
        self.worker: InferenceWorker | None = None
        self.updates: ModelUpdates | None = None
        self.latency = LatencyStats()
        self.slot = LatestSlot()
        self.dropped_points = 0
        self.received = 0  # = processed + skipped + rejected + errors + (<= 2 in flight)
        self.rejections = Rejections(self.get_logger())
        self.dropped: Counter[str] = Counter()  # decoded clouds without detections, by reason
        self._counts_lock = threading.Lock()
        self.arrivals = ArrivalClock()
        self._errors_reported = 0
        self._last_error = ""
        self.tf: TfListener | None = None
        self.tf_unavailable = 0  # lookups that failed (outputs kept in the cloud's frame)
        self._tf_fallbacks_reported = 0
        self._mount_heights: dict[str, float] = {}
        self._configured_publishers: list[Any] = []
        self._configured_services: list[Any] = []
        # Diagnostics run in every state: an unconfigured node reports that it has no model.
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        # Steady clock: with use_sim_time, diagnostics go on when /clock stops or jumps back.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics, clock=steady)

    @property
    def serving(self) -> ModelHolder:
        """The model holder, for the callbacks that exist only while the node is configured."""
        if self.holder is None:
            raise CheckpointError("no model loaded: the node is not configured")
        return self.holder

    # --------------------------------------------------------------------- lifecycle

    def _configure(self) -> None:
        check_choices(self.config, SHARED_CHOICES, InferenceConfigError)
        # A device it cannot have (or a bad value) fails configure here, with the reason.
        self.device, compute = apply_node_compute(self.config, inference_threads())
        self.get_logger().info(compute)
        self.holder = ModelHolder.from_checkpoint(self.checkpoint_path)
        reliable = detections_qos()
        self.detections_pub = self.create_lifecycle_publisher(
            Detection3DArray, DETECTIONS_TOPIC, reliable
        )
        self.markers_pub = self.create_lifecycle_publisher(MarkerArray, MARKERS_TOPIC, reliable)
        self._configured_publishers = [self.detections_pub, self.markers_pub]
        self.updates = updates = ModelUpdates(
            lambda: self.serving, self.checkpoint_path, self.get_logger()
        )
        # Own group: a reload waits for the loader without holding up cloud callbacks.
        services = MutuallyExclusiveCallbackGroup()
        self._configured_services = [
            self.create_service(Trigger, "~/reload", updates.on_reload, callback_group=services),
            self.create_service(
                Trigger, "~/rollback", updates.on_rollback, callback_group=services
            ),
        ]
        if self.config["target_frame"] or self.config["ground_frame"]:
            self.tf = TfListener(self)
        self.slot = LatestSlot()
        self.worker = InferenceWorker(
            self.holder,
            self.slot,
            self._infer,
            self._publish,
            on_error=self._on_inference_error,
            on_new_model=self._on_new_model,
        )
        self.worker.start()
        updates.start()
        self.get_logger().info(
            f"configured: {self.holder.current()[1]} from {self.checkpoint_path}"
        )

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Subscribe to clouds and model updates; detections are published from now on."""
        # The state machine activates configured nodes only.
        assert self.holder is not None and self.updates is not None
        self.active_subscriptions = [
            self.create_subscription(
                PointCloud2, POINTS_TOPIC, self._on_cloud, cloud_qos(self.config["qos"])
            ),
            self.create_subscription(
                ModelUpdate, UPDATE_TOPIC, self.updates.on_update, model_update_qos()
            ),
        ]
        self.arrivals.restart()
        result = super().on_activate(state)  # marks the node active
        self.get_logger().info(
            f"ready: serving {self.holder.current()[1]} from {self.checkpoint_path}; "
            f"{self.resolve_topic_name(POINTS_TOPIC)} ({self.config['qos']}) -> "
            f"{self.resolve_topic_name(DETECTIONS_TOPIC)}"
        )
        return result

    def _release(self) -> None:
        """Stop the worker and loader threads (waits for a frame in progress) and drop the
        model, publishers and services; whatever configure made so far."""
        if self.worker is not None:
            self.worker.stop()
        if self.updates is not None:
            self.updates.stop()
        self.worker = None
        for publisher in self._configured_publishers:
            self.destroy_lifecycle_publisher(publisher)
        for service in self._configured_services:
            self.destroy_service(service)
        self._configured_publishers, self._configured_services = [], []
        if self.tf is not None:
            self.tf.destroy()
        self.tf, self.holder, self.device = None, None, None
        self._mount_heights = {}

    # --------------------------------------------------------------------- clouds

    def _on_cloud(self, msg: PointCloud2) -> None:
        received_at = time.monotonic()
        self.arrivals.add(received_at)  # rejected clouds count too: the input is not stale
        with self._counts_lock:
            self.received += 1
        try:
            points, info = decode_cloud(
                msg, self.config["max_points"], self.config["intensity_mode"]
            )
        except CloudRejected as exc:
            self.rejections.add("cloud", exc.reason, exc.detail)
            return
        if info.num_dropped:
            with self._counts_lock:
                self.dropped_points += info.num_dropped
        self.slot.put(CloudFrame(msg.header, points, received_at))

    def _tf_failed(self, what: str, exc: Exception) -> None:
        with self._counts_lock:
            self.tf_unavailable += 1
        self.rejections.warn("tf", f"{what}: {exc}")

    def _z_shift(self, cloud_frame: str) -> float:
        """The z_shift parameter, or with ground_frame set the mount height from TF minus the
        model's sensor's (cached per frame: mounts are static)."""
        ground = self.config["ground_frame"]
        if not ground or self.tf is None:
            return float(self.config["z_shift"])
        meta = self.holder.current_meta if self.holder is not None else None
        sensor = PROFILES.get(str(meta.sensor).lower()) if meta is not None else None
        if sensor is None:
            self._tf_failed("no z_shift from TF", ValueError("the model's sensor has no profile"))
            return float(self.config["z_shift"])
        if cloud_frame not in self._mount_heights:
            try:
                height = float(self.tf.lookup(ground, cloud_frame)[2, 3])
            except TransformError as exc:
                self._tf_failed(f"no mount height of {cloud_frame!r} yet; z_shift parameter", exc)
                return float(self.config["z_shift"])
            self._mount_heights[cloud_frame] = height
            self.get_logger().info(
                f"{cloud_frame} is {height:.3f} m above {ground}: z_shift "
                f"{height - sensor.mount_height:+.3f} for {sensor.name}"
            )
        return self._mount_heights[cloud_frame] - sensor.mount_height

    def _infer(self, model: Any, frame: CloudFrame) -> Detections:
        threshold = float(self.get_parameter("score_threshold").value)
        z_shift = self._z_shift(frame.header.frame_id)
        if z_shift:
            model = HeightShiftedModel(model, z_shift)
        return model.predict([frame.points], threshold)[0]

    def _in_target_frame(
        self, frame_id: str, stamp_ns: int, detections: Detections
    ) -> tuple[str, Detections]:
        """``detections`` moved to target_frame with the transform at the cloud's stamp (the
        newest, counted, where TF has none at that time); kept in the cloud's frame (and
        counted) while TF cannot link the two."""
        target = self.config["target_frame"]
        if not target or target == frame_id or self.tf is None:
            return frame_id, detections
        try:
            matrix = self.tf.lookup(target, frame_id, stamp_ns)
        except TransformError as exc:
            self._tf_failed(f"detections stay in {frame_id!r}", exc)
            return frame_id, detections
        return target, dataclasses.replace(
            detections, boxes=transform_boxes(detections.boxes, matrix)
        )

    def _publish(self, frame: CloudFrame, detections: Detections, version: str) -> None:
        if not self.active:  # deactivated while the frame ran: lifecycle publishers are off
            with self._counts_lock:
                self.dropped[INACTIVE] += 1
            return
        stamp_ns = stamp_to_ns(frame.header.stamp)
        frame_id, detections = self._in_target_frame(frame.header.frame_id, stamp_ns, detections)
        header = Header(stamp=frame.header.stamp, frame_id=frame_id)
        self.detections_pub.publish(
            detections_to_ros(detections, stamp_ns=stamp_ns, frame_id=header.frame_id)
        )
        if self.markers_pub.get_subscription_count():  # ~30 ms of Python for 100 boxes
            lifetime = marker_lifetime_s(self.arrivals.rate_hz())
            self.markers_pub.publish(detections_to_markers(detections, header, lifetime_s=lifetime))
        self.latency.add(time.monotonic() - frame.received_at)

    def _on_inference_error(self, exc: Exception) -> None:
        stopping = self.worker is None or self.worker.stopping
        if not stopping and self.context.ok():  # else: shutting down mid-frame
            self._last_error = f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"inference failed: {self._last_error}")

    def _on_new_model(self, record: SwapRecord) -> None:
        gap = "?" if record.gap_s is None else f"{1e3 * record.gap_s:.1f}"  # None: no frame before
        self.get_logger().info(
            f"first frame on model {record.version}: {gap} ms after the last "
            f"frame of {record.previous_version}"
        )

    # --------------------------------------------------------------------- diagnostics

    def diagnostic_values(self) -> dict[str, str]:
        """Everything :meth:`_publish_diagnostics` reports, as strings ("model_version" is ""
        while no model is loaded)."""
        holder, worker = self.holder, self.worker  # a transition may clear them meanwhile
        if holder is None or worker is None:
            return {"model_version": "", "lifecycle_active": "false"}
        latency = self.latency.percentiles_ms()
        counts = holder.counts()
        rejected = self.rejections.counts("cloud")
        tf_fallbacks = self.tf.fallback_counts() if self.tf is not None else {}
        with self._counts_lock:
            dropped = {**dict(self.dropped), SUPERSEDED: self.slot.skipped}
            values = {
                "model_version": holder.current()[1],
                "latency_p50_ms": f"{latency['p50_ms']:.2f}",
                "latency_p95_ms": f"{latency['p95_ms']:.2f}",
                "received": str(self.received),
                "processed": str(worker.processed),
                "skipped": str(self.slot.skipped),
                "rejected": str(sum(rejected.values())),
                "dropped_points": str(self.dropped_points),
                "inference_errors": str(worker.errors),
                "tf_unavailable": str(self.tf_unavailable),
                "tf_newest_fallbacks": str(sum(tf_fallbacks.values())),
                "compute": serving_summary(holder.current()[0]),
                **device_values(self.device),
                **threads_status(),
            }
        values.update({f"rejected/{reason}": str(n) for reason, n in rejected.items()})
        values["dropped"] = str(sum(dropped.values()))
        values.update({f"dropped/{reason}": str(n) for reason, n in sorted(dropped.items())})
        values.update({f"tf_newest_fallbacks/{r}": str(n) for r, n in tf_fallbacks.items()})
        values["updates_accepted"] = str(counts["accepted"])
        values["updates_refused"] = str(sum(counts["refused"].values()))
        values.update(
            {f"updates_refused/{reason}": str(n) for reason, n in sorted(counts["refused"].items())}
        )
        gaps = [r.gap_s for r in holder.swaps if r.gap_s is not None]
        values["swaps"] = str(counts["swaps"])
        values["swap_gaps_ms"] = ",".join(f"{1e3 * g:.1f}" for g in gaps)
        rate = self.arrivals.rate_hz()
        values["input_rate_hz"] = "" if rate is None else f"{rate:.2f}"
        values["lifecycle_active"] = str(self.active).lower()
        # Every model change, in order, for tools that report them (dadt bringup).
        values["swaps_json"] = json.dumps([swap_entry(r) for r in holder.swaps])
        return values

    def _facts(self, values: dict[str, str]) -> InferenceFacts:
        errors = int(values.get("inference_errors", self._errors_reported))
        new_errors, self._errors_reported = max(0, errors - self._errors_reported), errors
        fallbacks = int(values.get("tf_newest_fallbacks", self._tf_fallbacks_reported))
        new_fallbacks = max(0, fallbacks - self._tf_fallbacks_reported)
        self._tf_fallbacks_reported = fallbacks
        return InferenceFacts(
            model_loaded=bool(values["model_version"]),
            active=self.active,
            silence_s=self.arrivals.silence_s(),
            rate_hz=self.arrivals.rate_hz(),
            expected_rate_hz=float(self.get_parameter("expected_rate_hz").value),
            latency_p95_ms=float(values.get("latency_p95_ms", 0.0)),
            latency_budget_ms=float(self.get_parameter("latency_budget_ms").value),
            new_inference_errors=new_errors,
            last_error=self._last_error,
            refused_update=self.updates.refused_update if self.updates is not None else "",
            new_tf_fallbacks=new_fallbacks,
        )

    def _publish_diagnostics(self) -> None:
        values = self.diagnostic_values()
        self.diagnostics_pub.publish(
            diagnostic_array(
                self.get_clock().now().to_msg(),
                f"{self.get_name()}: detector",
                self.get_fully_qualified_name(),
                inference_findings(self._facts(values)),
                f"serving {values['model_version']}" if self.active else "inactive",
                values,
            )
        )


def main(args: list[str] | None = None) -> int:
    """``ros2 run dadt_ros inference_node``: run the node until shutdown; the exit status."""
    return run_managed(InferenceNode, NODE_NAME, args, (InferenceConfigError, ParameterException))


if __name__ == "__main__":
    sys.exit(main())
